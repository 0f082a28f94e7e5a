"""Projection matrices against the book's equations (RTR4 §4.7) and the depth-precision edges."""

import itertools
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from animkit.errors import InputError
from animkit.math import projection as pr
from tests.conftest import shared_file

MAPPINGS = list(itertools.product(("right", "left"), (False, True), (False, True)))


def _clip(m, p):
    return m @ np.append(p, 1.0)


def _ndc(m, p):
    c = _clip(m, p)
    return c[:3] / c[3]


def _view_point(handedness, x, y, d):
    """A view-space point at distance d along the view direction."""
    return np.array([x, y, -d if handedness == "right" else d])


def test_frustum_gl_is_eq_4_74():
    l, r, b, t, n, f = -0.3, 0.5, -0.2, 0.4, 0.7, 50.0
    expected = np.array([
        [2 * n / (r - l), 0, (r + l) / (r - l), 0],
        [0, 2 * n / (t - b), (t + b) / (t - b), 0],
        [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
        [0, 0, -1, 0],
    ])
    # Tolerance: a few ulps of entries of size ~1 (different but equivalent operation order).
    np.testing.assert_allclose(pr.frustum(l, r, b, t, n, f, convention="gl"), expected, rtol=0, atol=1e-15)


def test_frustum_dx_is_eq_4_76_with_consistent_offsets():
    l, r, b, t, n, f = -0.3, 0.5, -0.2, 0.4, 0.7, 50.0
    # The book prints +(t+b)/(t-b) in row 1 but -(r+l)/(r-l) in row 0; only the same sign in
    # both maps [b, t] onto [-1, 1] with w = +z, so that is what the library implements.
    expected = np.array([
        [2 * n / (r - l), 0, -(r + l) / (r - l), 0],
        [0, 2 * n / (t - b), -(t + b) / (t - b), 0],
        [0, 0, f / (f - n), -f * n / (f - n)],
        [0, 0, 1, 0],
    ])
    m = pr.frustum(l, r, b, t, n, f, convention="dx")
    np.testing.assert_allclose(m, expected, rtol=0, atol=1e-15)
    # The bottom-left corner of the frustum at distance 3 lands on NDC (-1, -1).
    np.testing.assert_allclose(_ndc(m, [l * 3.0 / n, b * 3.0 / n, 3.0])[:2], [-1, -1], atol=1e-14)


def test_perspective_equals_glu_perspective_of_the_reference_scene():
    scene = json.loads(shared_file("render", "scene.json").read_text())
    cam = scene["camera"]
    m = pr.perspective(np.radians(cam["fovy_deg"]), 1.0, cam["near"], cam["far"])
    # Bit-identical: the renderer must see the very matrix llvmpipe was given.
    np.testing.assert_array_equal(m, np.array(scene["matrices"]["256x256"]["projection"]))


def test_infinite_far_is_eq_4_73_and_reversed_infinite_is_exact():
    n = 0.25
    gl = pr.perspective(1.0, 1.5, n, None)
    assert gl[2, 2] == -1.0 and gl[2, 3] == -2 * n and gl[3, 2] == -1.0
    assert np.array_equal(pr.perspective(1.0, 1.5, n, np.inf), gl)
    dx_rev = pr.perspective(1.0, 1.5, n, None, convention="dx", reversed_z=True)
    # z_ndc = n / d exactly: no rounding anywhere in the depth row.
    assert dx_rev[2].tolist() == [0.0, 0.0, 0.0, n]


@pytest.mark.parametrize("handedness,zero_to_one,reversed_z", MAPPINGS)
@pytest.mark.parametrize("far", [40.0, None])
def test_near_and_far_planes_map_to_the_ends_of_the_depth_range(handedness, zero_to_one, reversed_z, far):
    n = 0.5
    m = pr.frustum(-0.2, 0.3, -0.1, 0.25, n, far, handedness=handedness,
                   zero_to_one=zero_to_one, reversed_z=reversed_z)
    low = 0.0 if zero_to_one else -1.0
    z_near, z_far = (1.0, low) if reversed_z else (low, 1.0)
    # Corners of the near rectangle go to the corners of the NDC square.
    for x, y, ex, ey in [(-0.2, -0.1, -1, -1), (0.3, 0.25, 1, 1)]:
        q = _ndc(m, _view_point(handedness, x, y, n))
        np.testing.assert_allclose(q, [ex, ey, z_near], rtol=0, atol=1e-14)
    d_far = 1e15 if far is None else far
    q = _ndc(m, _view_point(handedness, 0.0, 0.0, d_far))
    # Infinite far: at d = 1e15 the depth is within 2n/d ~ 1e-15 of the limit.
    np.testing.assert_allclose(q[2], z_far, rtol=0, atol=1e-13)


@pytest.mark.parametrize("handedness,zero_to_one,reversed_z", MAPPINGS)
def test_orthographic_maps_the_box_onto_the_canonical_volume(handedness, zero_to_one, reversed_z):
    l, r, b, t, n, f = -2.0, 3.0, -1.0, 4.0, 0.5, 9.0
    m = pr.orthographic(l, r, b, t, n, f, handedness=handedness, zero_to_one=zero_to_one,
                        reversed_z=reversed_z)
    low = 0.0 if zero_to_one else -1.0
    z_near, z_far = (1.0, low) if reversed_z else (low, 1.0)
    assert m[3].tolist() == [0, 0, 0, 1]  # orthographic keeps w = 1
    np.testing.assert_allclose(_ndc(m, _view_point(handedness, l, b, n)), [-1, -1, z_near], atol=1e-14)
    np.testing.assert_allclose(_ndc(m, _view_point(handedness, r, t, f)), [1, 1, z_far], atol=1e-14)


def test_orthographic_gl_and_dx_forms_are_eqs_4_63_and_4_66():
    l, r, b, t, n, f = -2.0, 3.0, -1.0, 4.0, 0.5, 9.0
    # Eq. 4.63 with the book's n > f along -z: substitute n -> -n', f -> -f'.
    gl = np.array([[2 / (r - l), 0, 0, -(r + l) / (r - l)],
                   [0, 2 / (t - b), 0, -(t + b) / (t - b)],
                   [0, 0, 2 / (-f + n), -(-f - n) / (-f + n)],
                   [0, 0, 0, 1]])
    np.testing.assert_allclose(pr.orthographic(l, r, b, t, n, f), gl, atol=1e-15)
    # Eq. 4.66 looks down +z with positive n, f.
    dx = np.array([[2 / (r - l), 0, 0, -(r + l) / (r - l)],
                   [0, 2 / (t - b), 0, -(t + b) / (t - b)],
                   [0, 0, 1 / (f - n), -n / (f - n)],
                   [0, 0, 0, 1]])
    np.testing.assert_allclose(pr.orthographic(l, r, b, t, n, f, convention="dx"), dx, atol=1e-15)


def test_left_and_right_handed_differ_by_the_z_mirror():
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    for kw in ({}, {"zero_to_one": True}, {"reversed_z": True, "zero_to_one": True}):
        right = pr.perspective(0.8, 1.3, 0.1, 30.0, handedness="right", **kw)
        left = pr.perspective(0.8, 1.3, 0.1, 30.0, handedness="left", **kw)
        np.testing.assert_allclose(left @ mirror, right, atol=1e-15)


@pytest.mark.parametrize("far", [1e6, None])
@pytest.mark.parametrize("handedness,zero_to_one,reversed_z", MAPPINGS)
def test_depth_is_monotonic_from_near_1e_3(far, handedness, zero_to_one, reversed_z, float_dtype):
    m = pr.perspective(1.0, 1.0, 1e-3, far, handedness=handedness, zero_to_one=zero_to_one,
                       reversed_z=reversed_z, dtype=float_dtype)
    d = np.geomspace(1e-3, 1e6, 20001).astype(float_dtype)
    z_view = -d if handedness == "right" else d
    z = pr.ndc_depth(m, z_view)
    step = np.diff(z) * (-1 if reversed_z else 1)
    assert z.dtype == float_dtype
    assert np.isfinite(z).all()
    # Never out of order in either precision; in float64 the standard mapping still resolves
    # these 0.08 % steps (its worst spacing, 2n/d² · Δd at d = 1e6, is ~1e-12 ≫ 1e-16).
    assert (step >= 0).all()
    if float_dtype == np.float64:
        assert (step > 0).all()


@pytest.mark.parametrize("far", [1e6, None])
@pytest.mark.parametrize("handedness", ["right", "left"])
def test_float32_reversed_z_resolves_relative_steps_of_1e_5_everywhere(far, handedness):
    m = pr.perspective(1.0, 1.0, 1e-3, far, handedness=handedness, zero_to_one=True,
                       reversed_z=True, dtype=np.float32)
    top = 1e6 if far is not None else 1e30  # infinite far: "every distance" up to 1e30
    d = np.geomspace(1e-3, top / (1 + 2e-5), 50001).astype(np.float32)
    d_next = (d * np.float32(1 + 1e-5)).astype(np.float32)
    sign = -1 if handedness == "right" else 1
    z = pr.ndc_depth(m, sign * d)
    z_next = pr.ndc_depth(m, sign * d_next)
    assert z.dtype == np.float32
    assert (z_next < z).all(), f"unresolved at d = {d[~(z_next < z)][:5]}"


def test_ndc_depth_is_eq_4_78_with_the_books_example():
    m = pr.perspective(1.0, 1.0, 10.0, 110.0)
    # "if n' = 10 and f' = 110, when p_z is 60 units down -z the NDC depth is 0.833"
    assert pr.ndc_depth(m, -60.0) == pytest.approx(0.8333333333333, abs=1e-12)


def test_log_depth_spans_zero_to_one_and_matches_eq_4_79():
    far = 1e5
    w = np.array([0.0, 0.01, 1.0, 100.0, far])
    fc = 2 / np.log2(far + 1)
    gl = pr.log_depth(w, far)
    dx = pr.log_depth(w, far, zero_to_one=True)
    np.testing.assert_allclose(gl, w * (np.log2(1 + w) * fc - 1), rtol=1e-15)
    np.testing.assert_allclose(dx, w * np.log2(1 + w) * fc / 2, rtol=1e-15)
    window = dx[1:] / w[1:]
    assert window[-1] == pytest.approx(1.0, abs=1e-15)
    assert (np.diff(window) > 0).all()
    # Both forms give the same window depth once the GL NDC goes through (z + 1) / 2; the GL
    # form subtracts 1 and adds it back, so the agreement is absolute: a few ulps of 1.
    np.testing.assert_allclose((gl[1:] / w[1:] + 1) / 2, window, rtol=0, atol=1e-15)
    assert pr.log_depth(w.astype(np.float32), far).dtype == np.float32


def test_look_at_matches_the_reference_scene_and_is_rigid():
    scene = json.loads(shared_file("render", "scene.json").read_text())
    cam = scene["camera"]
    v = pr.look_at(cam["eye"], cam["center"], cam["up"])
    np.testing.assert_allclose(v, np.array(scene["matrices"]["256x256"]["view"]), rtol=0, atol=1e-15)


@pytest.mark.parametrize("handedness", ["right", "left"])
def test_look_at_puts_the_target_on_the_view_axis(handedness):
    eye, target = np.array([1.0, 2.0, 3.0]), np.array([-2.0, 0.5, 1.0])
    v = pr.look_at(eye, target, [0, 1, 0], handedness=handedness)
    np.testing.assert_allclose(v[:3, :3] @ v[:3, :3].T, np.eye(3), atol=1e-15)
    # Right-handed view of a right-handed world: a rotation; left-handed: a reflection.
    assert np.linalg.det(v[:3, :3]) == pytest.approx(1.0 if handedness == "right" else -1.0)
    dist = np.linalg.norm(target - eye)
    expected = [0, 0, -dist if handedness == "right" else dist]
    np.testing.assert_allclose((v @ np.append(target, 1))[:3], expected, atol=1e-14)
    np.testing.assert_allclose((v @ np.append(eye, 1))[:3], 0, atol=1e-14)
    # Up stays up: a point above the target lands at positive view y.
    assert (v @ np.append(target + [0, 1, 0], 1))[1] > 0


def test_viewport_maps_ndc_corners_to_the_window():
    vp = pr.viewport(640, 480)
    np.testing.assert_array_equal(vp @ [-1, -1, -1, 1], [0, 0, 0, 1])
    np.testing.assert_array_equal(vp @ [1, 1, 1, 1], [640, 480, 1, 1])
    np.testing.assert_array_equal(pr.viewport(640, 480, zero_to_one=True) @ [0, 0, 0.25, 1], [320, 240, 0.25, 1])


@pytest.mark.parametrize("call,name", [
    (lambda: pr.frustum(-1, 1, -1, 1, 1.0, 1.0), "near"),
    (lambda: pr.frustum(1, 1, -1, 1, 0.1, 10), "left"),
    (lambda: pr.frustum(-1, 1, 2, 2, 0.1, 10), "bottom"),
    (lambda: pr.orthographic(-1, 1, -1, 1, 3.0, 3.0), "near"),
    (lambda: pr.orthographic(0.5, 0.5, -1, 1, 0, 1), "left"),
    (lambda: pr.perspective(1.0, 1.0, 0.0, 10), "near"),
    (lambda: pr.perspective(1.0, 1.0, 2.0, 1.0), "far"),
    (lambda: pr.perspective(np.nan, 1.0, 0.1, 10), "fovy"),
    (lambda: pr.perspective(1.0, 1.0, 0.1, 10, convention="dx", handedness="right"), "handedness"),
    (lambda: pr.perspective(1.0, 1.0, 0.1, 10, convention="vk"), "convention"),
    (lambda: pr.orthographic(-1, 1, -1, 1, 0.1, np.inf), "far"),
    (lambda: pr.look_at([0, 0, 0], [0, 0, 0], [0, 1, 0]), "target"),
    (lambda: pr.look_at([0, 0, 0], [0, 1, 0], [0, 2, 0]), "up"),
    (lambda: pr.log_depth(1.0, np.inf), "far"),
])
def test_invalid_parameters_raise_input_error_naming_the_argument(call, name):
    with pytest.raises(InputError, match=name):
        call()


def test_parameters_broadcast_to_a_stack_of_matrices(float_dtype):
    fovy = np.array([0.5, 1.0, 1.5])
    stack = pr.perspective(fovy, 1.2, 0.1, 10.0, dtype=float_dtype)
    assert stack.shape == (3, 4, 4) and stack.dtype == float_dtype
    for i, f in enumerate(fovy):
        np.testing.assert_array_equal(stack[i], pr.perspective(f, 1.2, 0.1, 10.0, dtype=float_dtype))


@given(
    st.floats(-5, -0.01), st.floats(0.01, 5), st.floats(-5, -0.01), st.floats(0.01, 5),
    st.floats(0.01, 10), st.floats(1.01, 1000), st.sampled_from(MAPPINGS),
    st.floats(0, 1), st.floats(0, 1), st.floats(0, 1),
)
def test_points_inside_the_frustum_land_inside_the_ndc_cube(l, r, b, t, n, ratio, mapping, u, v, s):
    handedness, zero_to_one, reversed_z = mapping
    f = n * ratio
    m = pr.frustum(l, r, b, t, n, f, handedness=handedness, zero_to_one=zero_to_one, reversed_z=reversed_z)
    d = n + s * (f - n)
    x = (l + u * (r - l)) * d / n
    y = (b + v * (t - b)) * d / n
    q = _ndc(m, _view_point(handedness, x, y, d))
    low = 0.0 if zero_to_one else -1.0
    # Tolerance: relative rounding of ~1e-13 on coordinates of order 1 after the divide.
    assert np.all(q[:2] >= -1 - 1e-12) and np.all(q[:2] <= 1 + 1e-12)
    assert low - 1e-12 <= q[2] <= 1 + 1e-12


def test_directx_form_renders_the_same_image_as_the_opengl_form():
    eye, target, up = [1.6, 1.0, 3.2], [0.0, 0.2, 0.0], [0, 1, 0]
    gl = pr.perspective(0.9, 1.5, 0.1, 50.0, convention="gl") @ pr.look_at(eye, target, up)
    dx = pr.perspective(0.9, 1.5, 0.1, 50.0, convention="dx") @ pr.look_at(eye, target, up, handedness="left")
    pts = np.array([[0.3, -0.2, 0.5, 1.0], [-1.0, 0.7, -0.4, 1.0], [0.0, 0.0, 0.0, 1.0]]).T
    cg, cd = gl @ pts, dx @ pts
    # Same x, y and w (same screen position and winding); depth differs only by the range map.
    np.testing.assert_allclose(cd[[0, 1, 3]], cg[[0, 1, 3]], atol=1e-14)
    np.testing.assert_allclose(cd[2] / cd[3], (cg[2] / cg[3] + 1) / 2, atol=1e-14)
