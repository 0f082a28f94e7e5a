"""``render``: vertices and a camera in, a linear float image out — deferred, like a GPU would.

The order of work is what keeps it fast and what makes it match OpenGL: transform and clip,
rasterize and resolve visibility first (:mod:`animkit.render.raster`), then shade each visible
pixel exactly once (:mod:`animkit.render.shading`) with only the lights that can reach the
mesh. Matrices follow ``data_formats/README.md``: column vectors, float64; the clip-space
product is formed as float32(P @ V @ M) in float64, as the reference images were made. With
threads, the image is drawn in bands of rows in parallel, each band rasterized, resolved and
shaded on its own (NumPy releases the GIL inside its loops); the result does not depend on the
number of threads.
"""

import dataclasses
import threading

import numpy as np

from animkit import native, workers
from animkit.errors import InputError
from animkit.math import mesh, xform

from . import raster
from .lights import check_lights
from .shading import Material, shade

SHADING_MODES = ("pixel", "vertex", "flat")


@dataclasses.dataclass(frozen=True)
class RenderResult:
    """``color`` (H, W, 3) float32 linear RGB, not clamped; ``depth`` (H, W) float32 window
    depth (the clear value where nothing was drawn); ``mask`` (H, W) bool coverage;
    ``triangle`` (H, W) int32 index of the visible triangle, −1 for background."""

    color: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    triangle: np.ndarray


def _matrix(name, m):
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.isfinite(a).all():
        raise InputError(f"{name}: expected a finite 4x4 matrix, got shape {a.shape}")
    return a


def _projection_kind(p, depth, zero_to_one):
    """(zero_to_one, far distance) of a projection matrix, checked against the depth mode.

    Perspective rows are z_ndc = A + B / w with A = P22 / P32, B = P23. Reversed z has B > 0.
    The depth range is ambiguous from the matrix alone for the standard mapping (a [−1, 1]
    matrix is also a valid [0, 1] one with another near plane), so unless ``zero_to_one`` is
    given it follows the handedness (right: OpenGL [−1, 1]; left: DirectX [0, 1]); reversed
    matrices tell it exactly (A → 0 for [0, 1], A < −1 for [−1, 1]). Orthographic matrices
    follow their handedness too.
    """
    perspective = p[3, 3] == 0 and p[3, 2] != 0 and p[3, 0] == 0 and p[3, 1] == 0
    if not perspective:
        if depth == "log":
            raise InputError("depth: 'log' (eq. 4.79) needs a perspective projection; this one is orthographic")
        if zero_to_one is None:
            # P22 = s (z_far − z_near) / (f − n): its sign and the depth mode give the handedness
            # s, and left-handed means DirectX's [0, 1] as for perspective matrices.
            left = p[2, 2] > 0 if depth != "reversed" else p[2, 2] < 0
            zero_to_one = bool(left)
        return bool(zero_to_one), None
    a, b = p[2, 2] / p[3, 2], p[2, 3]
    reversed_z = b > 0
    if depth == "reversed" and not reversed_z:
        raise InputError("depth: 'reversed' needs a reversed-z projection (perspective(..., reversed_z=True))")
    if depth != "reversed" and reversed_z:
        raise InputError(f"depth: {depth!r} with a reversed-z projection would keep the farthest "
                         "surface; pass depth='reversed'")
    if zero_to_one is None:
        zero_to_one = a > -1 if reversed_z else p[3, 2] > 0
    z_far = (0.0 if zero_to_one else -1.0) if reversed_z else 1.0
    far = b / (z_far - a) if z_far != a else np.inf
    if depth == "log" and not np.isfinite(far):
        raise InputError("depth: 'log' (eq. 4.79) needs a finite far plane")
    return bool(zero_to_one), far


def _mesh_inputs(vertices, faces, normals):
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3 or v.dtype.kind not in "fiu":
        raise InputError(f"vertices: expected a (V, 3) float array, got {v.dtype} {v.shape}")
    f = np.asarray(faces)
    if f.size == 0:
        f = f.reshape(0, 3).astype(np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise InputError(f"faces: expected an integer (T, 3) array, got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        bad = int(np.flatnonzero((f < 0).any(1) | (f >= v.shape[0]).any(1))[0])
        raise InputError(f"faces: triangle {bad} = {f[bad].tolist()} indexes outside the {v.shape[0]} vertices")
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != v.shape:
            raise InputError(f"normals: expected shape {v.shape} like vertices, got {normals.shape}")
    return v, f, normals


def _gather(values, corners, weights):
    """Σ_k weights[k] · values[:, corners[k]] as (C, n) rows; values (C, V), corners and
    weights per corner as 1-D arrays (1-D gathers are several times faster than 2-D ones)."""
    out = np.empty((values.shape[0], corners[0].size), dtype=values.dtype)
    term = np.empty(corners[0].size, dtype=values.dtype)
    for c in range(values.shape[0]):
        # (v0 w0 + v1 w1) + v2 w2 in place: take() gathers faster than [], out= saves temporaries.
        row, acc = values[c], out[c]
        np.multiply(row.take(corners[0]), weights[0], out=acc)
        for k in (1, 2):
            acc += np.multiply(row.take(corners[k], out=term), weights[k], out=term)
    return out


def _normalize_rows(n):
    length = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    return n / np.where(length > 0, length, 1)


#: Below this much work (faces plus pixels / 4) one frame is drawn on one thread: handing
#: bands to a second thread costs more than it saves.
_MIN_PARALLEL_WORK = 40_000


def render(vertices, faces, *, view, projection, lights, material, width, height, shading="pixel",
           model=None, normals=None, background=(0, 0, 0), cull_backfaces=False, depth="standard",
           zero_to_one=None, threads=None):
    """Render a triangle mesh as OpenGL would: a :class:`RenderResult` of ``height`` × ``width``.

    Row 0 is the top of the image, pixel centres sit at +0.5, coverage follows GL's fill rule
    (:mod:`animkit.render.raster`), attributes are interpolated perspective-correctly, and
    triangles crossing the near plane are clipped in clip space. ``vertices`` (V, 3) and ``normals`` (V, 3) are object space; ``model`` (4×4, default
    identity) takes them to world space (normals by its inverse transpose); ``view`` and
    ``projection`` are 4×4 column-vector matrices (:mod:`animkit.math.projection`); the lights
    (:mod:`animkit.render.lights`) are world space, and the eye is the inverse view's
    translation. ``shading``: "pixel" (normals interpolated, renormalized per pixel), "vertex"
    (Gouraud) or "flat" (the triangle's normal, lit at each pixel's position). ``depth``:
    "standard", "reversed" or "log". ``zero_to_one`` overrides the projection's depth range
    when it cannot be told from the matrix (see :func:`_projection_kind`). ``threads`` (default
    :func:`animkit.native.default_threads`): the image is split into bands of rows drawn and
    shaded in parallel, as llvmpipe does with tiles; every pixel is computed from its own
    triangle alone, so the result is bit-identical for any number of threads.
    """
    if shading not in SHADING_MODES:
        raise InputError(f"shading: expected one of {SHADING_MODES}, got {shading!r}")
    raster.check_depth_mode(depth)
    if not isinstance(material, Material):
        raise InputError(f"material: expected animkit.render.Material, got {type(material).__name__}")
    lights = check_lights(lights)
    try:
        width, height = int(width), int(height)
    except (TypeError, ValueError):
        raise InputError(f"width, height: expected positive integers, got {width!r} x {height!r}") from None
    if width <= 0 or height <= 0:
        raise InputError(f"width, height: expected positive integers, got {width} x {height}")
    threads = native.check_threads(threads)
    bg = np.asarray(background, dtype=np.float32)
    if bg.shape != (3,):
        raise InputError(f"background: expected (r, g, b), got {background!r}")
    view = _matrix("view", view)
    projection = _matrix("projection", projection)
    model = np.eye(4) if model is None else _matrix("model", model)
    v, f, normals = _mesh_inputs(vertices, faces, normals)
    zero_to_one, far = _projection_kind(projection, depth, zero_to_one)

    v64 = v.astype(np.float64)
    mvp = (projection @ view @ model).astype(np.float32).astype(np.float64)
    # Clip coordinates as four contiguous rows (the same sums as (V, 4) + translation, which
    # broadcasts over a short innermost axis).
    prod = v64 @ mvp[:, :3].T
    clip = [prod[:, i] + mvp[i, 3] for i in range(4)]
    parallel = threads > 1 and f.shape[0] + width * height // 4 >= _MIN_PARALLEL_WORK
    surface_args = (v64, f, normals, model, view, lights, material, shading)
    # What shading reads does not depend on the raster setup: with threads, made meanwhile.
    # It is used only once a pixel is covered (a degenerate model matrix draws nothing and
    # must not fail for want of a normal matrix).
    if parallel:
        surface = _Once(workers.pool("render").submit(_Surface, *surface_args).result)
    else:
        surface = _Once(lambda: _Surface(*surface_args))
    tris = raster.prepare(clip, f, width, height, zero_to_one=zero_to_one, depth=depth, far=far,
                          cull_backfaces=cull_backfaces, pool=workers.pool("render") if parallel else None)

    color = np.empty((height * width, 3), dtype=np.float32)
    depth_img = np.empty(height * width, dtype=np.float32)
    tri_img = np.empty(height * width, dtype=np.int32)
    mask = np.empty(height * width, dtype=bool)

    def draw(band):
        # Each band owns its rows of the images: no two threads write the same element.
        rows = slice((height - 1 - band.hi) * width, (height - band.lo) * width)
        for c in range(3):  # per channel: far faster than broadcasting a 3-vector over rows
            color[rows, c] = bg[c]
        depth_img[rows] = 0.0 if depth == "reversed" else 1.0
        tri_img[rows] = -1
        mask[rows] = False
        if not tris.count:
            return
        frags = raster.rasterize_band(tris, band)
        if frags.pixels.size == 0:
            return
        depth_img[frags.pixels] = frags.depth
        tri_img[frags.pixels] = frags.triangle
        mask[frags.pixels] = True
        shaded = surface.get().shade(frags)
        flat, at = color.reshape(-1), frags.pixels * 3
        for c in range(3):  # three 1-D scatters: faster than one (n, 3) row scatter
            flat[at + c] = shaded[c]

    bands = raster.split_rows(tris, threads if parallel else 1)
    _run(draw, bands)
    return RenderResult(color.reshape(height, width, 3), depth_img.reshape(height, width),
                        mask.reshape(height, width), tri_img.reshape(height, width))


def _run(fn, items):
    """fn(item) for every item, on the calling thread and a shared pool (NumPy releases the
    GIL inside its loops, so the bands run in parallel). Each thread takes the next item not
    yet taken: on a busy machine a pool thread that has not started by the time the caller is
    free leaves its item to the caller instead of holding the frame up."""
    if len(items) == 1:
        fn(items[0])
        return
    queue, lock = list(reversed(items)), threading.Lock()

    def work():
        while True:
            with lock:
                if not queue:
                    return
                item = queue.pop()
            fn(item)

    futures = [workers.pool("render", len(items) - 1).submit(work) for _ in items[1:]]
    try:
        work()
    finally:
        for future in futures:
            future.result()


class _Once:
    """A value made on first use, once, whichever band asks first."""

    def __init__(self, make):
        self._make, self._lock, self._value = make, threading.Lock(), None

    def get(self):
        with self._lock:
            if self._value is None:
                self._value = self._make()
            return self._value


class _Surface:
    """What shading reads, prepared once per frame for all bands: world-space positions and
    normals (structure of arrays, (3, V), as the vertex shader makes them), the eye, and the
    lights that can reach the mesh."""

    def __init__(self, v64, f, normals, model, view, lights, material, shading):
        self.v64, self.f, self.material, self.shading = v64, f, material, shading
        self.world = (model[:3, :3] @ v64.T + model[:3, 3:4]).astype(np.float32)
        self.nmat = xform.normal_matrix(model)
        self.eye = np.linalg.inv(view)[:3, 3]
        # Light culling against the mesh's world bounding sphere: lights that cannot reach it
        # cost nothing more than this test.
        with np.errstate(invalid="ignore"):  # NaN vertices (of skipped triangles) must not void the bounds
            lo = np.nanmin(self.world, axis=1).astype(np.float64)
            hi = np.nanmax(self.world, axis=1).astype(np.float64)
        center, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2
        self.lights = [light for light in lights if light.reaches(center, radius)]
        self.n_world = None
        if shading != "flat":
            self.n_world = (self.nmat @ _vertex_normals(v64, f, normals).T).astype(np.float32)

    def shade(self, frags):
        """Colours (3, n) of the visible pixels: each pixel shaded once (deferred)."""
        corners = [self.f[:, k][frags.triangle] for k in range(3)]
        w = frags.weights.T.astype(np.float32)  # (3, n): one contiguous row per corner
        if self.shading == "vertex":
            # Gouraud: shade only the vertices of visible triangles, interpolate the colours.
            used = np.zeros(self.v64.shape[0], dtype=bool)
            for c in corners:
                used[c] = True
            used = np.flatnonzero(used)
            per_vertex = np.zeros((3, self.v64.shape[0]), dtype=np.float32)
            per_vertex[:, used] = shade(self.world[:, used], _normalize_rows(self.n_world[:, used]), self.eye,
                                        self.lights, self.material)
            return _gather(per_vertex, corners, w)
        p = _gather(self.world, corners, w)
        if self.shading == "flat":
            # The triangle's geometric normal (object space, float64 as the reference), lit at
            # every pixel's own position.
            a, b, c = (self.v64.T[:, k] for k in corners)
            e1, e2 = b - a, c - a
            fn = np.stack([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
                           e1[0] * e2[1] - e1[1] * e2[0]])
            # Row by row, not a BLAS product: each pixel's normal must not depend on which
            # other pixels share the call (a band's).
            m = self.nmat
            n_pix = np.stack([m[i, 0] * fn[0] + m[i, 1] * fn[1] + m[i, 2] * fn[2] for i in range(3)])
            n_pix = n_pix.astype(np.float32)
        else:
            # As the vertex shader: N · n per vertex, interpolated, normalized per pixel.
            n_pix = _gather(self.n_world, corners, w)
        return shade(p, _normalize_rows(n_pix), self.eye, self.lights, self.material)


def _vertex_normals(v64, f, normals):
    """Object-space vertex normals (V, 3): given, or area-weighted (float64) over the triangles
    that are drawn (a NaN triangle must not spoil the normals of its finite neighbours)."""
    if normals is not None:
        return np.asarray(normals, dtype=np.float64)
    finite = np.isfinite(v64).all(axis=1)
    if not finite.all():
        f = f[finite[f].all(axis=1)]
        v64 = np.where(finite[:, None], v64, 0.0)
    return mesh.vertex_normals(v64, f)
