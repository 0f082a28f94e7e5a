"""Scenes that are not in ../shared/data/render, checked against a real OpenGL implementation
(Mesa's llvmpipe through moderngl) drawn in the same test: every light type and falloff, the
DirectX form, reversed z (finite and infinite far), logarithmic depth, an orthographic camera,
a near plane cutting the mesh, back-face culling, a non-uniform model matrix.

Skipped, saying why, where moderngl or Mesa's EGL is missing (see ../shared/data/README.md for
the two install lines); tests/render/test_analytic.py holds closed-form checks that need no GL.
"""

import numpy as np
import pytest

from animkit.math import projection as pr
from animkit.render import (CapsuleLight, DirectionalLight, InverseSquare, Material, PointLight,
                            Smooth, SpotLight, glref, render)
from tests.render.scenes import load_mesh, psnr

W, H = 160, 120  # not square: aspect and row/column conventions both matter


@pytest.fixture(scope="module")
def gl():
    ok, why = glref.available()
    if not ok:
        pytest.skip(f"OpenGL reference unavailable: {why}")
    return why


@pytest.fixture(scope="module")
def spot():
    return load_mesh("spot")


def _camera(**kw):
    eye = kw.pop("eye", (1.6, 1.0, 3.2))
    view = pr.look_at(eye, (0.0, 0.1, 0.0), (0, 1, 0), handedness=kw.pop("handedness", "right"))
    proj = kw.pop("projection", None)
    if proj is None:
        proj = pr.perspective(np.radians(45), W / H, kw.pop("near", 0.1), kw.pop("far", 100.0), **kw)
    return view, proj


KEY = PointLight((3.0, 4.0, 3.0), (40.0, 38.0, 34.0), InverseSquare(epsilon=1.0, r_max=12.0))


def _compare(gl, mesh, *, lights, view, projection, material=Material("gooch"), shading="pixel",
             depth="standard", zero_to_one=False, cull_backfaces=False, model=None, far=None):
    kwargs = dict(view=view, projection=projection, lights=lights, material=material, width=W,
                  height=H, shading=shading, model=mesh["model"] if model is None else model,
                  background=(0.1, 0.1, 0.12), cull_backfaces=cull_backfaces, depth=depth)
    ours = render(mesh["positions"], mesh["faces"], **kwargs)
    scene = glref.GLScene(mesh["positions"], mesh["faces"], zero_to_one=zero_to_one, far=far, **kwargs)
    scene.draw()
    color, prim = scene.read()
    # The bar: PSNR ≥ 50 dB on the linear images (peak 1.0, stricter than the image
    # maximum) and the same coverage up to a handful of edge pixels.
    assert np.count_nonzero(ours.mask != (prim >= 0)) <= 4
    assert psnr(ours.color, color) >= 50
    assert ours.mask.sum() > 500, "the scene must actually show the mesh"
    return ours, prim


FALLOFFS = {
    "inverse_square_5_11": InverseSquare(r0=2.0),
    "epsilon_5_12": InverseSquare(r0=1.5, epsilon=0.5),
    "r_min_5_13": InverseSquare(r0=1.0, r_min=4.5),
    "windowed_5_14": InverseSquare(r0=1.0, epsilon=1.0, r_max=5.5),
    "smooth_5_16": Smooth(r_max=6.5),
    "r_min_and_epsilon_windowed": InverseSquare(r0=1.2, epsilon=0.3, r_min=4.6, r_max=6.0),
}


@pytest.mark.parametrize("name", list(FALLOFFS))
def test_point_light_falloffs_match_gl(gl, spot, name):
    light = PointLight((2.5, 3.0, 2.5), (30.0, 28.0, 25.0), FALLOFFS[name])
    view, proj = _camera()
    _compare(gl, spot, lights=[light], view=view, projection=proj)


@pytest.mark.parametrize("profile", ["frostbite", "threejs"])
@pytest.mark.parametrize("shading", ["pixel", "vertex"])
def test_spot_lights_match_gl(gl, spot, profile, shading):
    light = SpotLight((2.0, 3.0, 2.0), (-2.0, -3.0, -2.0), (60.0, 55.0, 50.0), umbra_deg=14.0,
                      penumbra_deg=6.0, falloff=InverseSquare(epsilon=1.0), profile=profile)
    view, proj = _camera()
    _compare(gl, spot, lights=[light], view=view, projection=proj, shading=shading)


def test_directional_and_capsule_lights_match_gl(gl, spot):
    lights = [DirectionalLight((-1.0, -1.0, -0.5), (0.6, 0.6, 0.7)),
              CapsuleLight((-2.0, 2.5, 1.5), (2.0, 2.5, 1.5), (12.0, 10.0, 8.0), Smooth(r_max=8.0))]
    view, proj = _camera()
    _compare(gl, spot, lights=lights, view=view, projection=proj, material=Material("lambert"))
    _compare(gl, spot, lights=lights, view=view, projection=proj, shading="flat")


def test_directx_form_matches_gl(gl, spot):
    view, proj = _camera(handedness="left", convention="dx")
    ours, _ = _compare(gl, spot, lights=[KEY], view=view, projection=proj, zero_to_one=True)
    view_gl, proj_gl = _camera()
    same = render(spot["positions"], spot["faces"], view=view_gl, projection=proj_gl, lights=[KEY],
                  material=Material("gooch"), width=W, height=H, model=spot["model"], background=(0.1, 0.1, 0.12))
    # Same picture as the OpenGL form (the matrices differ by the z mirror and depth range).
    assert psnr(ours.color, same.color) >= 50


@pytest.mark.parametrize("far", [100.0, None])
@pytest.mark.parametrize("zero_to_one", [True, False])
def test_reversed_z_matches_gl(gl, spot, far, zero_to_one):
    view, proj = _camera(far=far, zero_to_one=zero_to_one, reversed_z=True)
    ours, _ = _compare(gl, spot, lights=[KEY], view=view, projection=proj, depth="reversed",
                       zero_to_one=zero_to_one)
    assert (ours.depth[~ours.mask] == 0).all() and (ours.depth[ours.mask] > 0).all()


def test_log_depth_matches_gl(gl, spot):
    view, proj = _camera(near=0.01, far=1e5)
    ours, _ = _compare(gl, spot, lights=[KEY], view=view, projection=proj, depth="log", far=1e5)
    assert (ours.depth[ours.mask] < 1).all()


@pytest.mark.parametrize("convention", ["gl", "dx"])
def test_orthographic_camera_matches_gl(gl, spot, convention):
    view, _ = _camera(handedness="right" if convention == "gl" else "left")
    # Near 3.5 of a box centred 3.7 away: the orthographic near plane cuts the mesh too.
    proj = pr.orthographic(-1.6, 1.6, -1.2, 1.2, 3.5, 10.0, convention=convention)
    ours, _ = _compare(gl, spot, lights=[KEY], view=view, projection=proj, zero_to_one=convention == "dx")
    # Window depth is linear in distance: eye-to-surface distance d maps to (d − 3.5) / 6.5.
    assert 0 <= ours.depth[ours.mask].min() and ours.depth[ours.mask].max() < 0.3


@pytest.mark.parametrize("cull", [False, True])
def test_near_plane_cutting_the_mesh_with_and_without_culling_matches_gl(gl, spot, cull):
    # The eye is 3.7 from the model's centre; a near plane at 3.5 slices its front off, so the
    # inside (back faces) shows unless culled.
    view, proj = _camera(near=3.5, far=20.0)
    ours, prim = _compare(gl, spot, lights=[KEY], view=view, projection=proj, cull_backfaces=cull)
    full = render(spot["positions"], spot["faces"], view=view, projection=pr.perspective(
        np.radians(45), W / H, 0.1, 20.0), lights=[KEY], material=Material("gooch"), width=W, height=H,
        model=spot["model"])
    assert np.count_nonzero(ours.triangle != full.triangle) > 200, "the near plane must cut the mesh"
    if cull:
        assert ours.mask.sum() < full.mask.sum()


def test_non_uniform_model_matrix_matches_gl(gl, spot):
    c, s = np.cos(0.8), np.sin(0.8)
    rot = np.array([[c, 0, s, 0.1], [0, 1, 0, -0.2], [-s, 0, c, 0], [0, 0, 0, 1]]) @ np.diag([1.3, 0.7, 1.0, 1.0])
    view, proj = _camera()
    _compare(gl, spot, lights=[KEY], view=view, projection=proj, model=rot, shading="pixel")
    _compare(gl, spot, lights=[KEY], view=view, projection=proj, model=rot, shading="vertex")


def test_bunny_three_point_lights_matches_gl(gl):
    bunny = load_mesh("bunny")
    view, proj = _camera()
    lights = [KEY, PointLight((-3.5, 1.0, 2.0), (6.0, 8.0, 14.0), InverseSquare(epsilon=1.0, r_max=10.0)),
              PointLight((0.5, -2.5, -3.0), (12.0, 9.0, 5.0), InverseSquare(epsilon=1.0, r_max=4.5))]
    _compare(gl, bunny, lights=lights, view=view, projection=proj)
