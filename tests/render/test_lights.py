"""Lights and falloffs against RTR4 §5.2's equations; light culling; shading-model template."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from animkit.errors import InputError
from animkit.math import projection as pr
from animkit.render import (CapsuleLight, DirectionalLight, InverseSquare, Material, PointLight,
                            Smooth, SpotLight, render, shading)
from animkit.render.lights import three_point_rig

R = np.array([0.05, 0.5, 1.0, 2.0, 3.0, 4.9, 5.0, 7.5])


def _at_distances(light_pos, r):
    """(3, n) points at distances r from light_pos along +x."""
    return np.stack([light_pos[0] + r, np.full_like(r, light_pos[1]), np.full_like(r, light_pos[2])])


@pytest.mark.parametrize("falloff,formula", [
    (InverseSquare(r0=2.0), lambda r: (2.0 / r) ** 2),                                  # 5.11
    (InverseSquare(r0=1.5, epsilon=0.25), lambda r: 1.5 ** 2 / (r * r + 0.25)),          # 5.12
    (InverseSquare(r0=1.0, r_min=1.0), lambda r: (1.0 / np.maximum(r, 1.0)) ** 2),       # 5.13
    (InverseSquare(r0=1.0, epsilon=0.5, r_min=1.0, r_max=6.0),                           # all three
     lambda r: 1 / (np.maximum(r, 1.0) ** 2 + 0.5) * np.maximum(1 - (r / 6.0) ** 4, 0) ** 2),
    (InverseSquare(r0=1.0, epsilon=1.0, r_max=5.0),
     lambda r: 1 / (r * r + 1) * np.maximum(1 - (r / 5.0) ** 4, 0) ** 2),                # 5.12·5.14
    (Smooth(r_max=5.0), lambda r: np.maximum(1 - (r / 5.0) ** 2, 0) ** 2),               # 5.16
])
def test_falloffs_follow_the_equations(falloff, formula, float_dtype):
    pos = np.array([0.5, -1.0, 2.0])
    light = PointLight(pos, (2.0, 1.0, 0.5), falloff)
    p = _at_distances(pos, R).astype(float_dtype)
    l, c = light.evaluate(p)
    assert c.dtype == float_dtype
    rtol = 1e-5 if float_dtype == np.float32 else 1e-12  # float32: a few ulps through r² and the window
    np.testing.assert_allclose(c, np.outer([2.0, 1.0, 0.5], formula(R)), rtol=rtol, atol=1e-7)
    np.testing.assert_allclose(l, np.tile([[-1.0], [0.0], [0.0]], R.size), atol=1e-6)
    if falloff.range < np.inf:
        assert (c[:, R >= falloff.range] == 0).all()


@pytest.mark.parametrize("profile", ["frostbite", "threejs"])
def test_spot_profiles_follow_eq_5_18(profile):
    spot = SpotLight((0, 0, 0), (0, 0, -1), (1, 1, 1), umbra_deg=30, penumbra_deg=10,
                     falloff=InverseSquare(epsilon=1e9), profile=profile)
    # θp = 10°, θu = 30°: full light within 10°, none from 30° on, t² / smoothstep between.
    angles = np.radians([0, 5, 10, 15, 20, 25, 30, 45, 120])
    cos_u, cos_p = np.cos(np.radians(30)), np.cos(np.radians(10))
    t = np.clip((np.cos(angles) - cos_u) / (cos_p - cos_u), 0, 1)
    want = t * t if profile == "frostbite" else t * t * (3 - 2 * t)
    np.testing.assert_allclose(spot.directional(np.cos(angles)), want, atol=1e-15)
    assert want[0] == want[2] == 1 and want[6] == want[7] == want[8] == 0
    # Through evaluate (eq. 5.17): points at unit distance, where f_dist = 1 / (1 + ε).
    p = np.stack([np.sin(angles), np.zeros_like(angles), -np.cos(angles)])
    _, c = spot.evaluate(p)
    np.testing.assert_allclose(c[0], want / (1 + 1e9), rtol=1e-12, atol=1e-25)


def test_capsule_lights_from_the_closest_point_of_the_segment():
    cap = CapsuleLight((-1, 0, 0), (1, 0, 0), (1, 1, 1), InverseSquare())
    p = np.array([[0.3, 2.0, 0.0], [3.0, 0.0, 1.0], [-2.0, -1.0, 0.0]]).T
    l, c = cap.evaluate(p)
    closest = np.array([[0.3, 0, 0], [1, 0, 0], [-1, 0, 0]]).T
    d = closest - p
    r = np.linalg.norm(d, axis=0)
    np.testing.assert_allclose(l, d / r, atol=1e-15)
    np.testing.assert_allclose(c[0], 1 / r**2, rtol=1e-14)


def test_directional_light_vector_is_minus_the_direction():
    light = DirectionalLight((0, -2, 0), (0.5, 0.5, 0.5))
    l, c = light.evaluate(np.zeros((3, 4)))
    np.testing.assert_array_equal(l, np.tile([[0.0], [1.0], [0.0]], 4))
    assert light.reaches((1e9, 0, 0), 1.0)


def test_lights_out_of_range_are_culled_and_change_nothing():
    verts = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32)
    view = pr.look_at((0, 0, 3), (0, 0, 0), (0, 1, 0))
    proj = pr.perspective(1.0, 1.0, 0.1, 10)
    key = PointLight((0, 0, 2), (3, 3, 3), InverseSquare(epsilon=1.0, r_max=5.0))
    far = [PointLight((100 + i, 0, 0), (5, 5, 5), Smooth(3.0)) for i in range(20)]
    far += [SpotLight((0, 0, 2), (0, 0, 1), (9, 9, 9), 20, 10)]  # points away from the mesh
    far += [CapsuleLight((50, 50, 0), (60, 50, 0), (1, 1, 1), InverseSquare(r_max=2.0))]
    assert not any(light.reaches((0, 0, 0), 1.5) for light in far)
    kw = dict(view=view, projection=proj, material=Material("gooch"), width=32, height=32)
    a = render(verts, [[0, 1, 2]], lights=[key], **kw)
    b = render(verts, [[0, 1, 2]], lights=[key] + far, **kw)
    np.testing.assert_array_equal(a.color, b.color)


def test_spot_light_reaching_test_is_conservative():
    spot = SpotLight((0, 0, 0), (0, 0, -1), (1, 1, 1), 20, 5, Smooth(10.0))
    assert spot.reaches((0, 0, -5), 0.1)
    assert spot.reaches((3.0, 0, -5), 2.0)       # sphere pokes into the cone
    assert not spot.reaches((5.0, 0, -5), 1.0)   # 45° off axis, well outside
    assert not spot.reaches((0, 0, -12), 1.0)    # beyond the range


@pytest.mark.parametrize("make,match", [
    (lambda: InverseSquare(epsilon=-1.0), "epsilon"),
    (lambda: InverseSquare(r0=-1.0), "r0"),
    (lambda: Smooth(0.0), "r_max"),
    (lambda: SpotLight((0, 0, 0), (0, 0, 1), (1, 1, 1), 10, 20), "penumbra"),
    (lambda: SpotLight((0, 0, 0), (0, 0, 1), (1, 1, 1), 30, 20, profile="ies"), "profile"),
    (lambda: DirectionalLight((0, 0, 0), (1, 1, 1)), "direction"),
    (lambda: PointLight((0, 0), (1, 1, 1)), "position"),
    (lambda: Material("phong"), "model"),
    (lambda: Material("lambert", params={"highlight": 1}), "params"),
])
def test_invalid_light_and_material_parameters_raise_input_error(make, match):
    with pytest.raises(InputError, match=match):
        make()


unit = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
    lambda v: 0.1 < np.linalg.norm(v)).map(lambda v: np.array(v) / np.linalg.norm(v))


@given(unit, unit, unit)
def test_gooch_and_lambert_follow_eqs_5_19_to_5_21(n, l_dir, v_dir):
    eye = 5.0 * v_dir
    light = DirectionalLight(-l_dir, (0.7, 0.8, 0.9))
    p = np.zeros((3, 1), np.float32)
    nn = n.astype(np.float32)[:, None]
    surface = np.array([0.8, 0.55, 0.35])
    cool = np.array([0, 0, 0.55]) + 0.25 * surface
    warm = np.array([0.3, 0.3, 0]) + 0.25 * surface
    ndl = n @ l_dir
    s = np.clip(100 * ((2 * ndl * n - l_dir) @ v_dir) - 97, 0, 1)
    gooch = 0.5 * cool + max(ndl, 0) * np.array([0.7, 0.8, 0.9]) * (s * 2 + (1 - s) * warm)
    lambert = max(ndl, 0) * np.array([0.7, 0.8, 0.9]) * surface
    # float32 evaluation; the highlight's factor 100 turns 1e-7 into ~1e-5 (and a hair near
    # s's clamp points, where the formula is continuous).
    np.testing.assert_allclose(shading.shade(p, nn, eye, [light], Material("gooch"))[:, 0], gooch, atol=1e-4)
    np.testing.assert_allclose(shading.shade(p, nn, eye, [light], Material("lambert"))[:, 0], lambert, atol=1e-6)


def test_lambert_does_not_depend_on_the_eye():
    n = np.array([[0.0], [0.0], [1.0]], np.float32)
    light = DirectionalLight((0, -0.3, -1), (1, 1, 1))
    a = shading.shade(np.zeros((3, 1), np.float32), n, np.array([0.0, 0, 1]), [light], Material("lambert"))
    b = shading.shade(np.zeros((3, 1), np.float32), n, np.array([9.0, -3, 1]), [light], Material("lambert"))
    np.testing.assert_array_equal(a, b)


def test_a_new_shading_model_is_one_registered_subclass(monkeypatch):
    class Unlit(shading.ShadingModel):
        name = "unlit"
        defaults = {}
        constant_lit = True

        def constants(self, surface_color, params):
            return surface_color[:, None]

        def unlit(self, k, n, v):
            return k

        def lit(self, k, l, n, v, n_dot_l):
            return np.zeros((3, 1), np.float32)

    monkeypatch.setitem(shading.MODELS, "unlit", Unlit())
    out = shading.shade(np.zeros((3, 2), np.float32), np.tile([[0.0], [0.0], [1.0]], 2).astype(np.float32),
                        np.array([0.0, 0, 1]), [DirectionalLight((0, 0, -1), (1, 1, 1))],
                        Material("unlit", (0.1, 0.2, 0.3)))
    np.testing.assert_allclose(out, np.tile([[0.1], [0.2], [0.3]], 2), rtol=1e-6)


def test_three_point_rig_scales_with_the_bounds():
    small = three_point_rig((0, 0, 0), 1.2)
    big = three_point_rig((10, 0, 0), 12.0)
    assert len(small) == 3
    np.testing.assert_allclose(big[0].position - 10 * np.array([1, 0, 0]), 10 * small[0].position)
    p_small = np.array([[0.0], [1.2], [0.0]])
    p_big = np.array([[10.0], [12.0], [0.0]])
    np.testing.assert_allclose(big[0].evaluate(p_big)[1], small[0].evaluate(p_small)[1], rtol=1e-12)
