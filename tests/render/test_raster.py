"""Rasterization rules: fill rule, clipping, culling, depth test, degenerate input."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from animkit.errors import InputError
from animkit.math import projection as pr
from animkit.render import DirectionalLight, Material, render
from animkit.render.raster import rasterize

W, H = 40, 30


def _clip_from_window(xy, z=0.0):
    """Clip coordinates (w = 1) of window positions (GL: x right, y up from the bottom row)."""
    xy = np.asarray(xy, float)
    return np.column_stack([2 * xy[:, 0] / W - 1, 2 * xy[:, 1] / H - 1, np.full(len(xy), z), np.ones(len(xy))])


def _coverage_count(verts, faces):
    """How many triangles cover each pixel: rasterize them one at a time."""
    clip = _clip_from_window(verts)
    count = np.zeros((H, W), int)
    for f in faces:
        count += rasterize(clip, np.asarray([f]), W, H).mask
    return count


def test_two_triangles_sharing_a_diagonal_through_pixel_centres_cover_each_pixel_once():
    # Corners on pixel centres: the diagonal and all four sides pass exactly through centres.
    verts = [(5.5, 4.5), (25.5, 4.5), (25.5, 20.5), (5.5, 20.5)]
    count = _coverage_count(verts, [(0, 1, 2), (0, 2, 3)])
    assert count.max() == 1
    # Top-left rule (in the rasterizer's frame, y up): the left and the bottom side are owned, the
    # right and the top are not, so the square covers exactly 20 × 16 centres.
    assert count.sum() == 20 * 16
    rows_up = H - 1 - np.flatnonzero(count.any(1))
    cols = np.flatnonzero(count.any(0))
    assert cols.min() == 5 and cols.max() == 24 and rows_up.min() == 4 and rows_up.max() == 19


@pytest.mark.parametrize("jitter", [0.0, 0.37])
def test_a_full_screen_grid_of_triangles_covers_every_pixel_exactly_once(jitter):
    # 5 × 5 cells over the whole window, vertices on pixel centres (jitter 0) or off them;
    # alternating diagonals so that edges of every direction occur.
    rng = np.random.default_rng(7)
    gx = np.linspace(-2, W + 2, 6)
    gy = np.linspace(-2, H + 2, 6)
    xs, ys = np.meshgrid(gx, gy)
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    inner = (pts[:, 0] > 0) & (pts[:, 0] < W) & (pts[:, 1] > 0) & (pts[:, 1] < H)
    pts[inner] = np.floor(pts[inner]) + 0.5 + jitter * rng.uniform(-1, 1, (inner.sum(), 2))
    faces = []
    for j in range(5):
        for i in range(5):
            a, b, c, d = j * 6 + i, j * 6 + i + 1, (j + 1) * 6 + i + 1, (j + 1) * 6 + i
            faces += [(a, b, c), (a, c, d)] if (i + j) % 2 else [(a, b, d), (b, c, d)]
    assert (_coverage_count(pts, faces) == 1).all()


@settings(max_examples=25)
@given(st.lists(st.tuples(st.floats(-5, W + 5), st.floats(-5, H + 5)), min_size=4, max_size=4))
def test_any_convex_quad_split_along_either_diagonal_covers_each_pixel_exactly_once(corners):
    c = np.round(np.array(corners) * 2) / 2  # half-pixel lattice: edges often hit centres exactly
    # Order the four points around their centroid; keep strictly convex quads (a concave one
    # split along its outer diagonal overlaps itself).
    verts = c[np.argsort(np.arctan2(c[:, 1] - c[:, 1].mean(), c[:, 0] - c[:, 0].mean()))]
    e = np.roll(verts, -1, 0) - verts
    turn = e[:, 0] * np.roll(e, -1, 0)[:, 1] - e[:, 1] * np.roll(e, -1, 0)[:, 0]
    assume((turn > 0).all())
    counts = [_coverage_count(verts, split) for split in ([(0, 1, 2), (0, 2, 3)], [(0, 1, 3), (1, 2, 3)])]
    assert counts[0].max() <= 1 and counts[1].max() <= 1
    # Both splits cover the same centres: the quad's own, decided by its outer edges only.
    np.testing.assert_array_equal(counts[0], counts[1])


def _scene(verts, faces, **kw):
    eye = kw.pop("eye", (0.0, 0.0, 3.0))
    view = pr.look_at(eye, (0, 0, 0), (0, 1, 0))
    proj = kw.pop("projection", pr.perspective(np.radians(60), W / H, 0.1, 20.0))
    kw = {"width": W, "height": H, **kw}
    return render(np.asarray(verts, np.float32), np.asarray(faces), view=view, projection=proj,
                  lights=[DirectionalLight((0, 0, -1), (1, 1, 1))], material=Material("lambert"), **kw)


def test_a_triangle_crossing_the_near_plane_is_clipped_not_dropped():
    # A long floor triangle from behind the camera to far ahead: only the part beyond the near
    # plane shows, and it shows exactly where the floor is hit by pixel rays at distance ≥ near.
    near = 1.0
    verts = [(-3, -1, 6), (3, -1, 6), (0, -1, -10)]
    proj = pr.perspective(np.radians(60), W / H, near, 50.0)
    res = _scene(verts, [(0, 1, 2)], projection=proj, eye=(0.0, 0.0, 3.0))
    col = ((np.arange(W) + 0.5) / W * 2 - 1) * np.tan(np.radians(30)) * W / H
    row = (1 - (np.arange(H) + 0.5) / H * 2) * np.tan(np.radians(30))
    dx, dy = np.meshgrid(col, row)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(dy < 0, -1.0 / dy, np.inf)  # the floor y = −1 seen from y = 0 (eye at z = 3)
    hx, hz = dx * s, 3.0 - s
    a, b, c = (np.array(v)[[0, 2]] for v in verts)

    def side(p, q, x, z):
        return (q[0] - p[0]) * (z - p[1]) - (q[1] - p[1]) * (x - p[0])

    with np.errstate(invalid="ignore"):
        inside = (np.sign(side(a, b, hx, hz)) == np.sign(side(b, c, hx, hz))) & \
                 (np.sign(side(b, c, hx, hz)) == np.sign(side(c, a, hx, hz))) & (s >= near) & np.isfinite(s)
    assert inside.sum() > 200
    # The near plane passes through the triangle; a pixel centre within rounding of a projected
    # edge could go either way, so allow a couple (measured: none differ).
    assert np.count_nonzero(res.mask != inside) <= 2


def test_back_faces_are_drawn_unless_culled():
    cw = [(-1, -1, 0), (0, 1, 0), (1, -1, 0)]  # clockwise seen from +z
    assert _scene(cw, [(0, 1, 2)]).mask.sum() > 50
    assert _scene(cw, [(0, 1, 2)], cull_backfaces=True).mask.sum() == 0
    ccw = [(-1, -1, 0), (1, -1, 0), (0, 1, 0)]
    assert _scene(ccw, [(0, 1, 2)], cull_backfaces=True).mask.sum() > 50


def test_the_nearer_surface_wins_whatever_the_draw_order():
    near_tri = [(-1, -1, 0.5), (1, -1, 0.5), (0, 1, 0.5)]
    far_tri = [(-2, -2, -0.5), (2, -2, -0.5), (0, 2, -0.5)]
    verts = near_tri + far_tri
    for faces in ([(0, 1, 2), (3, 4, 5)], [(3, 4, 5), (0, 1, 2)]):
        res = _scene(verts, faces)
        tri = res.triangle[res.mask]
        near_index = faces.index((0, 1, 2))
        centre = res.triangle[H // 2, W // 2]
        assert centre == near_index and (tri == near_index).sum() < tri.size


def test_equal_depth_keeps_the_first_triangle_drawn():
    tri = [(-1, -1, 0), (1, -1, 0), (0, 1, 0)]
    res = _scene(tri + tri, [(0, 1, 2), (3, 4, 5)])
    assert (res.triangle[res.mask] == 0).all()


def test_zero_area_and_nan_triangles_are_skipped():
    good = [(-1, -1, 0), (1, -1, 0), (0, 1, 0)]
    bad = [(0.2, 0.2, 0), (0.4, 0.4, 0), (0.6, 0.6, 0), (np.nan, 0, 0), (0.5, 0.5, 0), (0, 0.5, 0)]
    clean = _scene(good, [(0, 1, 2)])
    dirty = _scene(good + bad, [(3, 4, 5), (0, 1, 2), (6, 7, 8), (0, 0, 1)])
    np.testing.assert_array_equal(dirty.color, clean.color)
    np.testing.assert_array_equal(dirty.depth, clean.depth)
    assert set(np.unique(dirty.triangle)) == {-1, 1}


def test_a_nan_neighbour_does_not_spoil_the_shared_vertices_normals():
    good = [(-1, -1, 0), (1, -1, 0), (0, 1, 0.5)]
    clean = _scene(good, [(0, 1, 2)])
    dirty = _scene(good + [(np.nan, 0, 0)], [(0, 1, 3), (0, 1, 2)])
    np.testing.assert_array_equal(dirty.color, clean.color)


def test_an_empty_mesh_renders_the_background():
    res = _scene(np.zeros((0, 3)), np.zeros((0, 3), int), background=(0.2, 0.3, 0.4))
    assert not res.mask.any()
    np.testing.assert_array_equal(res.color, np.broadcast_to(np.float32([0.2, 0.3, 0.4]), (H, W, 3)))
    assert (res.depth == 1.0).all() and (res.triangle == -1).all()


def test_huge_triangles_are_cut_at_the_guard_band_and_cover_the_screen():
    big = [(-1e7, -1e7, 0), (1e7, -1e7, 0), (0, 1e7, 0)]
    res = _scene(big, [(0, 1, 2)])
    assert res.mask.all()


@pytest.mark.parametrize("bad,match", [
    (dict(shading="phong"), "shading"),
    (dict(depth="w"), "depth"),
    (dict(depth="reversed"), "depth"),
    (dict(width=0), "width"),
    (dict(background=(1, 2)), "background"),
])
def test_invalid_arguments_raise_input_error(bad, match):
    with pytest.raises(InputError, match=match):
        _scene([(-1, -1, 0), (1, -1, 0), (0, 1, 0)], [(0, 1, 2)], **bad)


def test_bad_mesh_arrays_raise_input_error():
    with pytest.raises(InputError, match="faces"):
        _scene([(-1, -1, 0), (1, -1, 0), (0, 1, 0)], [(0, 1, 3)])
    with pytest.raises(InputError, match="vertices"):
        _scene([(-1, -1), (1, -1), (0, 1)], [(0, 1, 2)])
    with pytest.raises(InputError, match="depth"):
        _scene([(-1, -1, 0), (1, -1, 0), (0, 1, 0)], [(0, 1, 2)], depth="log",
               projection=pr.orthographic(-1, 1, -1, 1, 0.1, 10))
    with pytest.raises(InputError, match="reversed"):
        _scene([(-1, -1, 0), (1, -1, 0), (0, 1, 0)], [(0, 1, 2)],
               projection=pr.perspective(1.0, 1.0, 0.1, None, reversed_z=True, zero_to_one=True))
