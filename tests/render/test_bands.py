"""Bands of rows on threads, and the hierarchical z test for back faces: neither may change a
single bit of the image (every pixel is computed from its own triangle alone; a dropped back
face could not have won a pixel)."""

import numpy as np
import pytest

from animkit.errors import InputError
from animkit.math import projection as pr
from animkit.render import InverseSquare, Material, PointLight, SpotLight, pipeline, raster, render
from animkit.render.preview import render_preview
from tests.render.scenes import load_mesh, reference_scene

FIELDS = ("color", "depth", "mask", "triangle")


def _assert_same(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.fixture
def always_split(monkeypatch):
    """Split every frame into bands, however little work it holds."""
    monkeypatch.setattr(pipeline, "_MIN_PARALLEL_WORK", 0)


@pytest.fixture(scope="module")
def spot():
    return load_mesh("spot")


@pytest.fixture(scope="module")
def bunny():
    return load_mesh("bunny")


def _camera(width, height, **kw):
    eye = kw.pop("eye", (1.6, 1.0, 3.2))
    view = pr.look_at(eye, (0.0, 0.1, 0.0), (0, 1, 0))
    proj = pr.perspective(np.radians(45), width / height, kw.pop("near", 0.1), kw.pop("far", 100.0), **kw)
    return view, proj


KEY = PointLight((3.0, 4.0, 3.0), (40.0, 38.0, 34.0), InverseSquare(epsilon=1.0, r_max=12.0))
SPOT_LIGHT = SpotLight((2.0, 3.0, 2.0), (-2.0, -3.0, -2.0), (60.0, 55.0, 50.0), umbra_deg=14.0,
                       penumbra_deg=6.0, falloff=InverseSquare(epsilon=1.0))

# Scenes that reach every branch a band takes differently from the whole image: clipped pieces
# (near plane through the mesh), log and reversed depth, culling, all three shading modes, an
# odd size (bands of unequal heights), and a mesh partly off screen (clamped boxes).
SCENES = {
    "pixel": {},
    "vertex": dict(shading="vertex"),
    "flat": dict(shading="flat"),
    "near plane cuts the mesh": dict(camera=dict(near=3.5, far=20.0)),
    "near plane cuts, culled": dict(camera=dict(near=3.5, far=20.0), cull_backfaces=True),
    "log depth": dict(camera=dict(near=0.01, far=1e5), depth="log", far=1e5),
    "reversed z": dict(camera=dict(far=None, zero_to_one=True, reversed_z=True), depth="reversed"),
    "partly off screen": dict(camera=dict(eye=(0.9, 0.6, 1.6)), shading="flat"),
}


@pytest.mark.parametrize("scene", list(SCENES))
def test_any_number_of_threads_draws_the_same_bits(spot, always_split, scene):
    kw = dict(SCENES[scene])
    width, height = 161, 123
    view, proj = _camera(width, height, **kw.pop("camera", {}))
    kw.pop("far", None)
    args = dict(view=view, projection=proj, lights=[KEY, SPOT_LIGHT], material=Material("gooch"),
                width=width, height=height, model=spot["model"], **kw)
    one = render(spot["positions"], spot["faces"], threads=1, **args)
    assert one.mask.sum() > 1000  # the scene shows the mesh
    for threads in (2, 3, 7):
        _assert_same(render(spot["positions"], spot["faces"], threads=threads, **args), one)


def test_bunny_reference_scene_is_the_same_on_one_and_two_threads(bunny):
    kwargs, _ = reference_scene(512)
    args = dict(kwargs, model=bunny["model"], normals=bunny["vertex_normals"])
    # Enough work to be split by default: the default is the threaded path.
    tris = bunny["faces"].shape[0]
    assert tris + 512 * 512 // 4 >= pipeline._MIN_PARALLEL_WORK
    _assert_same(render(bunny["positions"], bunny["faces"], threads=2, **args),
                 render(bunny["positions"], bunny["faces"], threads=1, **args))


def test_bands_cover_every_row_once_and_hold_every_triangle_that_reaches_them(bunny):
    kwargs, _ = reference_scene(256)
    m = bunny["model"]
    mvp = kwargs["projection"] @ kwargs["view"] @ m
    p = np.c_[bunny["positions"].astype(np.float64), np.ones(len(bunny["positions"]))]
    tris = raster.prepare(p @ mvp.T, bunny["faces"], 256, 256)
    whole = raster.rasterize_band(tris, raster.Band(0, 255))
    bands = raster.split_rows(tris, 3)
    assert [b.hi for b in bands[1:]] == [b.lo - 1 for b in bands[:-1]]
    assert bands[0].hi == 255 and bands[-1].lo == 0
    sizes = [b.triangles.size for b in bands]
    assert max(sizes) < 0.5 * tris.count  # about a third each
    parts = [raster.rasterize_band(tris, b) for b in bands]
    for name in ("pixels", "triangle", "weights", "depth"):
        np.testing.assert_array_equal(np.concatenate([getattr(f, name) for f in parts]), getattr(whole, name))


def _without_hierarchical_z(monkeypatch):
    monkeypatch.setattr(raster, "_HIZ_MIN_BACK", 10 ** 12)


def test_hierarchical_z_drops_most_hidden_back_faces_of_a_closed_mesh(bunny, monkeypatch):
    kwargs, _ = reference_scene(256)
    args = dict(kwargs, model=bunny["model"], normals=bunny["vertex_normals"], threads=1)
    dropped = []
    real = raster._occluded

    def counting(*a):
        out = real(*a)
        dropped.append((out.sum(), out.size))
        return out

    monkeypatch.setattr(raster, "_occluded", counting)
    with_test = render(bunny["positions"], bunny["faces"], **args)
    (hidden, back), = dropped
    assert hidden > 0.8 * back  # a closed mesh hides nearly all its back faces
    _without_hierarchical_z(monkeypatch)
    _assert_same(with_test, render(bunny["positions"], bunny["faces"], **args))


@pytest.mark.parametrize("depth", ["standard", "reversed"])
def test_back_faces_at_equal_depth_drawn_first_keep_their_pixels(monkeypatch, depth):
    # A finely tessellated square drawn twice at the same depth: first as back faces (clockwise),
    # then as front faces. GL's LESS (GREATER) test keeps the first drawn on equal depth, so
    # every pixel shows a back face: the hierarchical test must not drop any (its bound is
    # strict).
    n, size = 48, 128
    g = np.linspace(-1.0, 1.0, n + 1)
    xs, ys = np.meshgrid(g, g)
    verts = np.c_[xs.ravel(), ys.ravel(), np.zeros(xs.size)].astype(np.float32)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    front = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    back = front[:, ::-1]
    faces = np.r_[back, front]
    assert back.shape[0] >= raster._HIZ_MIN_BACK
    # Facing the camera: one window depth everywhere, so the strictness of the bound matters.
    view = pr.look_at((0.0, 0.0, 3.0), (0, 0, 0), (0, 1, 0))
    if depth == "reversed":
        proj = pr.perspective(np.radians(45), 1.0, 0.1, 100.0, zero_to_one=True, reversed_z=True)
    else:
        proj = pr.perspective(np.radians(45), 1.0, 0.1, 100.0)
    args = dict(view=view, projection=proj, lights=[KEY], material=Material("lambert"), width=size,
                height=size, depth=depth, threads=1)
    res = render(verts, faces, **args)
    assert res.mask.sum() > 0.3 * size * size
    assert (res.triangle[res.mask] < back.shape[0]).all()
    _without_hierarchical_z(monkeypatch)
    _assert_same(res, render(verts, faces, **args))


def test_hierarchical_z_keeps_back_faces_seen_through_a_cut(spot, monkeypatch):
    # The near plane slices the front off: the inside (back faces) shows and must be drawn.
    view, proj = _camera(200, 150, near=3.5, far=20.0)
    args = dict(view=view, projection=proj, lights=[KEY], material=Material("gooch"), width=200,
                height=150, model=spot["model"], threads=1)
    monkeypatch.setattr(raster, "_HIZ_MIN_BACK", 100)
    res = render(spot["positions"], spot["faces"], **args)
    _without_hierarchical_z(monkeypatch)
    _assert_same(res, render(spot["positions"], spot["faces"], **args))


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_bad_thread_counts_raise_input_error(threads):
    with pytest.raises(InputError, match="threads"):
        render(np.zeros((3, 3), np.float32), [(0, 1, 2)], view=np.eye(4), projection=np.eye(4), lights=[],
               material=Material(), width=4, height=4, threads=threads)


def test_preview_passes_threads_through(always_split):
    # A turntable of a small sequence: any thread count draws the same images.
    rng = np.random.default_rng(3)
    verts = rng.normal(size=(200, 3)).astype(np.float32)
    faces = rng.integers(0, 200, (400, 3))
    one = render_preview(verts, faces, width=64, height=48, turntable=3, threads=1)
    two = render_preview(verts, faces, width=64, height=48, turntable=3, threads=2)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(InputError, match="threads"):
        render_preview(verts, faces, width=8, height=8, threads=0)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_flattening_model_matrix_draws_the_background_without_error(always_split, threads):
    # diag(1, 1, 0) squashes a tilted square into a line seen edge-on: nothing is covered, so
    # no normal matrix (singular here) is ever needed.
    verts = np.array([[-1, -1, -1], [1, -1, 1], [1, 1, 1], [-1, 1, -1]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    view = pr.look_at((3.0, 0.0, 0.0), (0, 0, 0), (0, 1, 0))
    res = render(verts, faces, view=view, projection=pr.perspective(np.radians(45), 1.0, 0.1, 10.0),
                 lights=[KEY], material=Material(), width=32, height=32, model=np.diag([1.0, 1.0, 0.0, 1.0]),
                 background=(0.1, 0.2, 0.3), threads=threads)
    assert not res.mask.any()
    np.testing.assert_array_equal(res.color, np.broadcast_to(np.float32([0.1, 0.2, 0.3]), (32, 32, 3)))


def test_huge_thread_counts_are_capped_by_the_rows(spot, always_split):
    kwargs, _ = reference_scene(64)
    a = render(spot["positions"], spot["faces"], model=spot["model"], threads=10 ** 6, **kwargs)
    b = render(spot["positions"], spot["faces"], model=spot["model"], threads=1, **kwargs)
    _assert_same(a, b)
    # Bands of at least 8 rows: a 64-row image is split 8 ways at most, whatever was asked.
    clip = np.array([[-1.0, -1.0, 0.0, 1.0], [1.0, -1.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0]])
    tris = raster.prepare(clip, [(0, 1, 2)], 64, 64)
    assert len(raster.split_rows(tris, 10 ** 6)) <= 8
