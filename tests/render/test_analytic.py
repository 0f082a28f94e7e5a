"""Closed-form checks that need no OpenGL: planes whose position, normal and depth at every
pixel centre follow from the camera, shaded with the book's equations written out here in
float64 (independently of animkit.render.shading)."""

import numpy as np
import pytest

from animkit.math import projection as pr
from animkit.render import (CapsuleLight, DirectionalLight, InverseSquare, Material, PointLight,
                            Smooth, SpotLight, render)

W, H = 48, 36
# Tolerance: the renderer shades in float32 (as a GPU); Gooch's highlight factor multiplies the
# error of r·v by 100, so ~1e-7 · 100 · |c| ≲ 1e-4 absolute on colours of order 1.
ATOL = 3e-4


def _falloff(kind, r):
    if kind == "eps":
        return 1.0 / (r * r + 0.5) * np.maximum(1 - (r / 7.0) ** 4, 0) ** 2  # 5.12 · 5.14
    if kind == "smooth":
        return np.maximum(1 - (r / 6.0) ** 2, 0) ** 2  # 5.16
    raise AssertionError(kind)


def _expected(p, n, eye, model, lights_desc, surface=np.array([0.8, 0.55, 0.35])):
    """Eqs. 5.6–5.8 and 5.19–5.21 in float64 for points p (m, 3), normals n (m, 3)."""
    v = eye - p
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    cool = np.array([0, 0, 0.55]) + 0.25 * surface
    warm = np.array([0.3, 0.3, 0]) + 0.25 * surface
    c = 0.5 * cool[None] * np.ones_like(p) if model == "gooch" else np.zeros_like(p)
    for kind, args in lights_desc:
        if kind == "directional":
            l = np.broadcast_to(-np.asarray(args["direction"]) / np.linalg.norm(args["direction"]), p.shape)
            cl = np.broadcast_to(args["color"], p.shape)
        else:
            src = np.asarray(args["position"], float)[None]
            if kind == "capsule":
                a, b = np.asarray(args["a"], float), np.asarray(args["b"], float)
                t = np.clip(((p - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
                src = a + t[:, None] * (b - a)
            d = src - p
            r = np.linalg.norm(d, axis=1)
            l = d / r[:, None]
            f = _falloff(args["falloff"], r)
            if kind == "spot":
                s = np.asarray(args["direction"], float)
                s /= np.linalg.norm(s)
                cos_u, cos_p = np.cos(np.radians(args["umbra"])), np.cos(np.radians(args["penumbra"]))
                t = np.clip((-(l @ s) - cos_u) / (cos_p - cos_u), 0, 1)
                f = f * (t * t if args["profile"] == "frostbite" else t * t * (3 - 2 * t))
            cl = np.asarray(args["color"])[None] * f[:, None]
        ndl = np.sum(l * n, axis=1)
        if model == "gooch":
            r_vec = 2 * ndl[:, None] * n - l
            s = np.clip(100 * np.sum(r_vec * v, axis=1) - 97, 0, 1)
            lit = s[:, None] * 2.0 + (1 - s[:, None]) * warm
        else:
            lit = surface[None]
        c = c + np.clip(ndl, 0, 1)[:, None] * cl * lit
    return c


def _build(kind, args):
    fo = {"eps": InverseSquare(r0=1.0, epsilon=0.5, r_max=7.0), "smooth": Smooth(6.0)}.get(args.get("falloff"))
    if kind == "directional":
        return DirectionalLight(args["direction"], args["color"])
    if kind == "point":
        return PointLight(args["position"], args["color"], fo)
    if kind == "spot":
        return SpotLight(args["position"], args["direction"], args["color"], args["umbra"], args["penumbra"], fo,
                         profile=args["profile"])
    return CapsuleLight(args["a"], args["b"], args["color"], fo)


LIGHTS = {
    "directional": [("directional", dict(direction=(-0.3, -0.2, -1.0), color=(0.9, 0.8, 0.7)))],
    "point_windowed": [("point", dict(position=(0.4, 0.6, 1.2), color=(3.0, 2.5, 2.0), falloff="eps"))],
    "point_smooth": [("point", dict(position=(-0.5, 0.2, 0.9), color=(2.0, 2.5, 3.0), falloff="smooth"))],
    "spot_frostbite": [("spot", dict(position=(0.0, 0.0, 2.0), direction=(0.1, 0.0, -1.0), color=(5.0, 5.0, 4.0),
                                     umbra=25.0, penumbra=10.0, falloff="eps", profile="frostbite"))],
    "spot_threejs": [("spot", dict(position=(0.0, 0.0, 2.0), direction=(0.1, 0.0, -1.0), color=(5.0, 5.0, 4.0),
                                   umbra=25.0, penumbra=10.0, falloff="eps", profile="threejs"))],
    "capsule": [("capsule", dict(position=None, a=(-0.8, 0.3, 0.7), b=(0.8, -0.2, 0.7), color=(1.5, 1.2, 1.0),
                                 falloff="smooth"))],
}

QUAD = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], np.float32)
QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]])


def _pixel_rays():
    col = (np.arange(W) + 0.5) / W * 2 - 1
    row = 1 - (np.arange(H) + 0.5) / H * 2
    return np.meshgrid(col, row)  # NDC x, y of every pixel centre, row 0 at the top


@pytest.mark.parametrize("model", ["gooch", "lambert"])
@pytest.mark.parametrize("name", list(LIGHTS))
def test_orthographic_plane_is_shaded_by_the_books_equations(model, name):
    eye = np.array([0.0, 0.0, 3.0])
    view = pr.look_at(eye, (0, 0, 0), (0, 1, 0))
    proj = pr.orthographic(-1.2, 1.2, -0.9, 0.9, 0.5, 10.0)
    lights = [_build(k, a) for k, a in LIGHTS[name]]
    res = render(QUAD, QUAD_FACES, view=view, projection=proj, lights=lights, material=Material(model),
                 width=W, height=H)
    x, y = _pixel_rays()
    p = np.stack([x * 1.2, y * 0.9, np.zeros_like(x)], -1).reshape(-1, 3)
    want = _expected(p, np.tile([0, 0, 1.0], (p.shape[0], 1)), eye, model, LIGHTS[name])
    assert res.mask.all()
    np.testing.assert_allclose(res.color.reshape(-1, 3), want, rtol=0, atol=ATOL)
    # Orthographic depth is linear in distance: plane at distance 3 of [0.5, 10] → window depth.
    np.testing.assert_allclose(res.depth, (3.0 - 0.5) / 9.5, rtol=0, atol=1e-6)


def _tilted_plane_hits(eye, target, fovy, near, far, normal, point):
    """World-space hit of each pixel-centre ray with a plane, and its view distance."""
    view = pr.look_at(eye, target, (0, 1, 0))
    rot = view[:3, :3]
    x, y = _pixel_rays()
    t = np.tan(fovy / 2)
    dirs_view = np.stack([x * t * W / H, y * t, -np.ones_like(x)], -1).reshape(-1, 3)
    dirs = dirs_view @ rot  # rows: Rᵀ d
    s = ((point - eye) @ normal) / (dirs @ normal)
    return eye + s[:, None] * dirs, s  # s = distance along −z_view (dirs have z_view = −1)


@pytest.mark.parametrize("shading", ["pixel", "vertex", "flat"])
def test_perspective_interpolation_is_perspective_correct(shading):
    # A tilted plane seen in perspective: positions at pixel centres are ray-plane hits, which
    # screen-linear interpolation would miss by up to several percent of the plane's extent.
    eye, target, fovy = np.array([0.5, 0.8, 2.5]), np.array([0.0, 0.0, 0.0]), np.radians(50)
    normal = np.array([0.0, 0.6, 0.8])
    u = np.cross(normal, [1.0, 0, 0]); u /= np.linalg.norm(u)
    wv = np.cross(normal, u)
    corners = np.array([a * 4 * u + b * 4 * wv for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1)]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), normal) < 0:
        faces = faces[:, ::-1]
    desc = LIGHTS["point_windowed"]
    lights = [_build(k, a) for k, a in desc]
    proj = pr.perspective(fovy, W / H, 0.1, 50.0)
    res = render(corners, faces, view=pr.look_at(eye, target, (0, 1, 0)), projection=proj, lights=lights,
                 material=Material("lambert"), width=W, height=H, shading=shading)
    hits, dist = _tilted_plane_hits(eye, target, fovy, 0.1, 50.0, normal, np.zeros(3))
    assert res.mask.all()
    if shading == "vertex":
        # Gouraud: colours at the corners, interpolated perspective-correctly, i.e. linearly in
        # world space over the triangle that covers the pixel.
        vc = _expected(corners.astype(float), np.tile(normal, (4, 1)), eye, "lambert", desc)
        want = np.empty_like(hits)
        for i, tri in enumerate(res.triangle.reshape(-1)):
            a, b, c = corners[faces[tri]].astype(float)
            m = np.stack([b - a, c - a], 1)
            uv = np.linalg.lstsq(m, hits[i] - a, rcond=None)[0]
            want[i] = vc[faces[tri]].T @ np.array([1 - uv.sum(), uv[0], uv[1]])
    else:
        want = _expected(hits, np.tile(normal, (hits.shape[0], 1)), eye, "lambert", desc)
    np.testing.assert_allclose(res.color.reshape(-1, 3), want, rtol=0, atol=ATOL)
    # Window depth of the GL projection at each hit's view distance (float32 z-buffer: ~1 ulp).
    want_depth = 0.5 * pr.ndc_depth(proj, -dist) + 0.5
    np.testing.assert_allclose(res.depth.reshape(-1), want_depth, rtol=0, atol=2e-6)


def test_flat_shading_uses_each_triangles_own_normal_at_each_pixels_position():
    # A tent of two triangles with different normals; flat shading lights each pixel with its
    # triangle's geometric normal at its interpolated position.
    verts = np.array([[-2, -2, 0], [2, -2, 0], [0, 0, 1.0], [2, 2, 0], [-2, 2, 0]], np.float32)
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    eye = np.array([0.0, 0.0, 4.0])
    view = pr.look_at(eye, (0, 0, 0), (0, 1, 0))
    proj = pr.orthographic(-1, 1, -0.75, 0.75, 0.5, 10.0)
    desc = LIGHTS["point_windowed"]
    res = render(verts, faces, view=view, projection=proj, lights=[_build(k, a) for k, a in desc],
                 material=Material("gooch"), width=W, height=H, shading="flat")
    x, y = _pixel_rays()
    xy = np.stack([x.reshape(-1), (y * 0.75).reshape(-1)], 1)
    tri = res.triangle.reshape(-1)
    assert set(np.unique(tri)) <= {0, 1, -1} and (tri >= 0).sum() > 0.3 * tri.size
    covered = tri >= 0
    n = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]]).astype(float)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    nt = n[tri[covered]]
    a = verts[faces[tri[covered], 0]].astype(float)
    z = a[:, 2] - ((xy[covered] - a[:, :2]) * nt[:, :2]).sum(1) / nt[:, 2]  # on the triangle's plane
    p = np.column_stack([xy[covered], z])
    want = _expected(p, nt, eye, "gooch", desc)
    np.testing.assert_allclose(res.color.reshape(-1, 3)[covered], want, rtol=0, atol=ATOL)
