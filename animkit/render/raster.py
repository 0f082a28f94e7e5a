"""Triangle rasterization with OpenGL's rules, vectorized over triangles and pixels.

What it reproduces (and why each choice):

- Vertices are snapped to 1/256 of a pixel (8 sub-pixel bits, as Mesa's llvmpipe) and coverage is
  decided with exact integer edge functions, so shared edges are watertight and the result does
  not depend on floating-point rounding inside the inner loop.
- Fill rule: a pixel centre exactly on an edge belongs to the triangle for which that edge is a
  "top" or "left" edge in the rasterizer's own frame — GL window coordinates with y counted from
  the first row written (GL's bottom row). In image terms (row 0 at the top) that is
  bottom-left. This is what llvmpipe does; two triangles sharing an edge never both cover, and
  never both miss, a pixel centre on it.
- Clipping against the near and far planes of the depth range happens in clip space before the
  divide (a crossing triangle is cut, not dropped); triangles so large that their fixed-point
  edge functions could overflow int64 are also cut at a guard band far outside the viewport.
- Triangles entirely outside one plane of the view volume, with no pixel centre in their
  bounding box, zero area, or non-finite coordinates are skipped before any per-pixel work.
- Per-pixel work is binned: each triangle is evaluated over a fixed window of 1–16 pixels per
  axis fitting its bounding box (larger boxes are split into 16 × 16 tiles), one vectorized
  pass per window shape. Visibility is one ``np.minimum.at`` over int64 keys that
  pack the float32 depth above the triangle index: smallest depth wins and, on equal depth, the
  triangle drawn first, as GL's LESS test.
- Work is split as llvmpipe splits it: :func:`prepare` does the per-vertex part once per frame,
  then :func:`rasterize_band` draws one band of rows (:func:`split_rows`), so bands can run on
  threads. Planes are anchored where the whole image's box puts them and per-pixel weights come
  from exact integer edge functions, so a pixel's result never depends on its band.
- Within a band front faces are drawn first, and back faces that a hierarchical z test proves
  hidden behind them are dropped before any per-pixel work (most of a closed mesh's).
"""

import dataclasses
import sys

import numpy as np

from animkit.errors import InputError

SUBPIXEL_BITS = 8
ONE = 1 << SUBPIXEL_BITS
HALF = ONE // 2
#: largest window (per axis) evaluated for one triangle; bigger bounding boxes are tiled.
TILE = 16
_WINDOWS = (1, 2, 3, 4, 5, 6, 8, 12, 16)
_NO_KEY = np.iinfo(np.int64).max
_OFFSETS = {w: np.arange(w, dtype=np.int32) for w in _WINDOWS}


@dataclasses.dataclass(frozen=True)
class Coverage:
    """What the rasterizer saw at each visible pixel (row 0 at the top of the image).

    ``pixels``: linear indices ``row * width + column`` of the covered pixels; ``triangle``: the
    index (row of ``faces``) of the visible triangle there; ``weights``: ``(n, 3)`` float64
    perspective-correct barycentric weights of that triangle's three corners at the pixel
    centre; ``depth``: ``(H, W)`` float32 window depth, the clear value where nothing was drawn.
    """

    pixels: np.ndarray
    triangle: np.ndarray
    weights: np.ndarray
    depth: np.ndarray
    width: int
    height: int

    @property
    def mask(self):
        m = np.zeros(self.width * self.height, dtype=bool)
        m[self.pixels] = True
        return m.reshape(self.height, self.width)


def _clip_against(corners, weights, parent, plane):
    """Sutherland–Hodgman of triangles against one plane (plane · c ≥ 0 is kept), vectorized.

    ``weights`` (R, 3, 3) carry each corner as a combination of the parent triangle's original
    corners, so that attributes can be interpolated after clipping. Orientation is preserved.
    """
    dist = corners @ plane
    inside = dist >= 0
    count = inside.sum(1)
    keep = count == 3
    out_c, out_w, out_p = [corners[keep]], [weights[keep]], [parent[keep]]

    def rolled(sel, first):
        order = (first[:, None] + np.arange(3)) % 3
        rows = np.flatnonzero(sel)[:, None]
        return corners[rows, order], weights[rows, order], dist[rows, order], parent[sel]

    def cut(ca, wa, da, cb, wb, db):
        t = (da / (da - db))[:, None]
        return ca + t * (cb - ca), wa + t * (wb - wa)

    one = count == 1  # one corner inside: a smaller triangle
    if one.any():
        c, w, d, p = rolled(one, np.argmax(inside[one], axis=1))
        a_c, a_w = cut(c[:, 0], w[:, 0], d[:, 0], c[:, 1], w[:, 1], d[:, 1])
        b_c, b_w = cut(c[:, 0], w[:, 0], d[:, 0], c[:, 2], w[:, 2], d[:, 2])
        out_c.append(np.stack([c[:, 0], a_c, b_c], 1))
        out_w.append(np.stack([w[:, 0], a_w, b_w], 1))
        out_p.append(p)
    two = count == 2  # one corner outside: a quad, split in two triangles
    if two.any():
        c, w, d, p = rolled(two, np.argmin(inside[two], axis=1))
        a_c, a_w = cut(c[:, 1], w[:, 1], d[:, 1], c[:, 0], w[:, 0], d[:, 0])
        b_c, b_w = cut(c[:, 2], w[:, 2], d[:, 2], c[:, 0], w[:, 0], d[:, 0])
        out_c += [np.stack([a_c, c[:, 1], c[:, 2]], 1), np.stack([a_c, c[:, 2], b_c], 1)]
        out_w += [np.stack([a_w, w[:, 1], w[:, 2]], 1), np.stack([a_w, w[:, 2], b_w], 1)]
        out_p += [p, p]
    return np.concatenate(out_c), np.concatenate(out_w), np.concatenate(out_p)


def _clip_planes(z_low, guard):
    """Planes (a · c ≥ 0 inside) in clip space: the depth range, then the guard band."""
    return np.array([
        [0.0, 0.0, 1.0, -z_low],  # z ≥ z_low · w (near plane, or far when reversed)
        [0.0, 0.0, -1.0, 1.0],    # z ≤ w
        [-1.0, 0.0, 0.0, guard], [1.0, 0.0, 0.0, guard],
        [0.0, -1.0, 0.0, guard], [0.0, 1.0, 0.0, guard],
    ])


_N_CLIP = 6          # outcode bits 0-5: planes that are clipped against
_CULL_MASK = 0x3FF   # bits 0-9: also x, y beyond ±w (outside the viewport: cull only)
_NON_FINITE = 1 << 10


def _outcodes(comps, planes):
    """Bit i set where a clip-space point (x, y, z, w given as four arrays) is outside plane i
    (the six clip planes, then x > w, x < −w, y > w, y < −w); bit 10 for non-finite points."""
    x, y, z, w = comps
    code = np.zeros(x.shape, dtype=np.int32)
    with np.errstate(invalid="ignore"):
        for i in range(_N_CLIP):
            # a · c without its zero terms (and unit factors): each plane reads two coordinates.
            # Same value wherever the point is finite (non-finite ones are flagged below).
            a = planes[i]
            terms = [comps[j] if a[j] == 1 else a[j] * comps[j] for j in range(4) if a[j] != 0]
            value = terms[0]
            for t in terms[1:]:
                value = value + t
            code |= (value < 0).astype(np.int32) << i
        for i, out in enumerate((x > w, x < -w, y > w, y < -w)):
            code |= out.astype(np.int32) << (_N_CLIP + i)
    code |= (~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & np.isfinite(w))).astype(np.int32) << 10
    return code


_COORD_LIMIT = 2 ** 30


def _to_window(comps, width, height, zero_to_one):
    """Window x, y (fixed point, int32), window z and 1/w of clip-space points (x, y, z, w
    given as four arrays).

    Corners of drawn triangles lie within the guard band (|x|, |y| ≤ 2^20 pixels, 2^28 units):
    int32 holds them and their differences; products of differences are formed in int64."""
    x, y, z, w = comps
    inv_w = 1.0 / w
    xw = (x * inv_w + 1.0) * (width / 2.0)
    yw = (y * inv_w + 1.0) * (height / 2.0)
    zn = z * inv_w
    zw = zn if zero_to_one else 0.5 * zn + 0.5
    with np.errstate(invalid="ignore"):
        X = np.rint(xw * ONE)
        Y = np.rint(yw * ONE)
    # Non-finite or far-away values (only in triangles that are skipped or clipped) must not
    # poison the int cast.
    X = np.clip(np.where(np.isfinite(X), X, 0), -_COORD_LIMIT, _COORD_LIMIT).astype(np.int32)
    Y = np.clip(np.where(np.isfinite(Y), Y, 0), -_COORD_LIMIT, _COORD_LIMIT).astype(np.int32)
    return X, Y, zw, inv_w


# Window index for a bounding box of n pixels (n ≥ TILE: the tiled last window).
_BIN_OF = np.minimum(np.searchsorted(np.asarray(_WINDOWS), np.arange(TILE + 1)), len(_WINDOWS) - 1)


def _window_bins(n):
    """Index into _WINDOWS of the smallest window covering n pixels (the last one tiles)."""
    return _BIN_OF[np.clip(n, 0, TILE)]


def _covered_centres(counts, needs_box, nx, ny, edges64, edges32):
    """(triangle, column offset, row offset) of every pixel centre each triangle covers.

    Triangles come sorted by window shape (``counts`` per shape key); ``edges64`` are the
    (3, R) int64 biased edge functions at each box's first centre and their x and y steps,
    ``edges32`` the same in int32 (exact for untiled boxes).
    """
    e_start, step_x, step_y = edges64
    n_bins = len(_WINDOWS)
    # Per-pixel pass, one NumPy expression per window shape. Arrays are laid out (edge, window
    # row, window column, triangle): the triangle axis is innermost and long, which keeps
    # NumPy's broadcasting loops fast (a short innermost axis costs ~20× more per element).
    frag_tri, frag_x, frag_y = [], [], []
    ends = np.cumsum(counts)
    for key in np.flatnonzero(counts):
        lo, hi = int(ends[key] - counts[key]), int(ends[key])
        wx, wy = _WINDOWS[key // n_bins], _WINDOWS[key % n_bins]
        cx = _OFFSETS[wx][None, :, None]  # (1, wx, 1) offsets from the box corner
        cy = _OFFSETS[wy][:, None, None]  # (wy, 1, 1)
        tiled = wx == TILE or wy == TILE
        if tiled:
            t = np.arange(lo, hi)
            # Split bounding boxes larger than a window into tiles of the window's size (int64).
            tx = (nx[t] + wx - 1) // wx
            tiles = tx * ((ny[t] + wy - 1) // wy)
            t = np.repeat(t, tiles)
            k = np.arange(t.size) - np.repeat(np.cumsum(tiles) - tiles, tiles)
            tx_rep = np.repeat(tx, tiles)
            ox, oy = (k % tx_rep) * wx, (k // tx_rep) * wy
            cx = cx + ox  # (1, wx, m)
            cy = cy + oy  # (wy, 1, m)
            e0, sx, sy = e_start[:, t], step_x[:, t], step_y[:, t]
        else:
            # No tiling: the group is a contiguous slice (no gather) in int32.
            e0, sx, sy = (a[:, lo:hi] for a in edges32)
            t = None
        m = hi - lo if t is None else t.size
        # Edge functions (3, wy, wx, m); inside where all three (and the box limits where the
        # screen border clamped the box) are ≥ 0: one sign test on their OR (negative iff one is).
        term = (e0[:, None, None, :] + sx[:, None, None, :] * cx) + sy[:, None, None, :] * cy
        acc = term[0] | term[1] | term[2]
        if needs_box[key] or tiled:
            rows = slice(lo, hi) if t is None else t
            acc |= (nx[rows] - 1 - cx) | (ny[rows] - 1 - cy)
        flat = np.flatnonzero(acc >= 0)
        rest, m_idx = np.divmod(flat, m)
        yy, xx = np.divmod(rest, wx)
        if tiled:  # add the tile's origin
            xx = xx + ox[m_idx]
            yy = yy + oy[m_idx]
        frag_x.append(xx)
        frag_y.append(yy)
        frag_tri.append(m_idx + lo if t is None else t[m_idx])
    return frag_tri, frag_x, frag_y


@dataclasses.dataclass(frozen=True)
class Triangles:
    """Triangles ready for the per-pixel pass, shared read-only by every band of one frame.

    Per "vertex" (the mesh's vertices, then three corners per clipped triangle): fixed-point
    window ``X``, ``Y`` (int32), the interpolated depth ``value`` (window z, or 1/w for log
    depth) and ``inv_w``. Per triangle, in draw order (the unclipped ones in face order, then
    the clipped pieces): its corners' vertex ``ids`` and the ``parent`` face; ``clip_weights``
    (pieces, 3, 3) express a clipped piece's corners in its parent's.
    """

    X: np.ndarray
    Y: np.ndarray
    value: np.ndarray
    inv_w: np.ndarray
    ids: tuple
    parent: np.ndarray
    n_direct: int
    clip_weights: np.ndarray | None
    width: int
    height: int
    depth: str
    far: float | None
    cull_backfaces: bool

    @property
    def count(self):
        return self.parent.size


def prepare(clip, faces, width, height, *, zero_to_one=False, depth="standard", far=None,
            cull_backfaces=False, pool=None):
    """The per-frame, per-vertex part of rasterization: outcodes, culling of triangles outside
    the view volume or with a non-finite corner, clipping of those crossing a clip plane, and
    the window transform. A :class:`Triangles` (arguments as :func:`rasterize`; ``clip`` may
    also be its four columns x, y, z, w as 1-D arrays, which are faster to read). With an
    executor ``pool``, the window transform runs there while the triangles are classified."""
    width, height = int(width), int(height)
    if isinstance(clip, (list, tuple)):
        comps = [np.asarray(c, dtype=np.float64) for c in clip]
    else:
        clip = np.asarray(clip, dtype=np.float64)
        comps = [np.ascontiguousarray(clip[:, i]) for i in range(4)]
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    z_low = 0.0 if zero_to_one else -1.0
    corner_ids = [np.ascontiguousarray(faces[:, k]) for k in range(3)]

    # Guard band: |window coordinate| ≤ 2^20 pixels keeps edge functions (2^28)² below 2^63.
    guard = float(2 ** 21) / max(width, height) - 1.0
    planes = _clip_planes(z_low, guard)
    window = None if pool is None else pool.submit(_to_window, comps, width, height, zero_to_one)
    # Classify vertices once, triangles by their corners' outcodes: all outside one plane →
    # culled; some outside a clip plane → clipped; NaN anywhere → skipped.
    code = _outcodes(comps, planes)
    c0, c1, c2 = (code[ids] for ids in corner_ids)
    both = c0 & c1 & c2
    either = c0 | c1 | c2
    live = ((both & _CULL_MASK) == 0) & ((either & _NON_FINITE) == 0)
    crossing = live & ((either & ((1 << _N_CLIP) - 1)) != 0)
    direct = np.flatnonzero(live & ~crossing)

    ids = tuple(c[direct] for c in corner_ids)
    X, Y, zw, inv_w = _to_window(comps, width, height, zero_to_one) if window is None else window.result()
    parent, clip_weights = direct, None
    if crossing.any():
        idx = np.flatnonzero(crossing)
        c = np.stack([a[faces[idx]] for a in comps], axis=-1)  # (n, 3 corners, 4)
        wts, p = np.broadcast_to(np.eye(3), (idx.size, 3, 3)).copy(), idx
        for k in range(_N_CLIP):
            if (c @ planes[k] < 0).any():
                c, wts, p = _clip_against(c, wts, p, planes[k])
        # The pieces' corners become vertices of their own, after the mesh's.
        piece = X.size + 3 * np.arange(p.size)
        ids = tuple(np.concatenate([ids[k], piece + k]) for k in range(3))
        corners = _to_window([c[..., i] for i in range(4)], width, height, zero_to_one)
        X, Y, zw, inv_w = (np.concatenate([a, b.reshape(-1)]) for a, b in zip((X, Y, zw, inv_w), corners))
        parent, clip_weights = np.concatenate([parent, p]), wts
    return Triangles(X, Y, inv_w if depth == "log" else zw, inv_w, ids, parent, direct.size, clip_weights,
                     width, height, depth, far, cull_backfaces)


@dataclasses.dataclass(frozen=True)
class Band:
    """Rows ``lo``..``hi`` (GL rows, counted from the bottom) and the triangles that may reach
    them (indices into :class:`Triangles`, or None for all)."""

    lo: int
    hi: int
    triangles: np.ndarray | None = None


def split_rows(tris, n):
    """``n`` bands of rows with about as many triangles each (a triangle spanning two bands is
    drawn in both, clamped to each). Bands come top of the image first."""
    height = tris.height
    n = max(1, min(int(n), height // 8))  # bands of 8 rows at least
    if n == 1 or tris.count == 0:
        return [Band(0, height - 1)]
    # The row of the centre at or below each vertex: a triangle's rows lie between its
    # corners' smallest and largest (its box rounds inwards).
    row = (tris.Y - HALF) >> SUBPIXEL_BITS
    first = np.clip(row[tris.ids[0]], 0, height - 1)
    cum = np.cumsum(np.bincount(first, minlength=height))
    cuts = np.searchsorted(cum, cum[-1] * np.arange(1, n) / n, side="right") + 1
    cuts = np.unique(np.clip(cuts, 1, height - 1))
    band_of = np.searchsorted(cuts, row, side="right").astype(np.int16)
    b = [band_of[ids] for ids in tris.ids]
    low = np.minimum(np.minimum(b[0], b[1]), b[2])
    high = np.maximum(np.maximum(b[0], b[1]), b[2])
    edges = [0, *cuts.tolist(), height]
    bands = [Band(edges[k], edges[k + 1] - 1, np.flatnonzero((low <= k) & (high >= k)))
             for k in range(len(edges) - 1)]
    return bands[::-1]


@dataclasses.dataclass(frozen=True)
class Fragments:
    """The visible pixels of one band: image indices ``pixels`` (ascending), the visible
    ``triangle`` (face index), perspective-correct corner ``weights`` (n, 3) float64 and the
    window ``depth`` (n,) float32 there."""

    pixels: np.ndarray
    triangle: np.ndarray
    weights: np.ndarray
    depth: np.ndarray


_NO_FRAGMENTS = Fragments(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)),
                          np.zeros(0, np.float32))


def rasterize_band(tris, band):
    """Coverage, visibility and corner weights of the triangles in one band of rows.

    Every value at a pixel is computed from that pixel and its triangle alone, with planes
    anchored where the whole-image box would put them, so a pixel comes out bit-identical
    whichever band (and thread) draws it. Per-triangle data is kept as one 1-D array per
    corner (structure of arrays): NumPy gathers and arithmetic on 1-D arrays are several times
    faster than on (T, 3) rows.

    Front faces are drawn first; then back faces whose nearest possible depth is behind
    everything already drawn over their box (a hierarchical z test, as GPUs do) are dropped
    before any per-pixel work: on a closed mesh that is nearly all of them. They could not
    have won a pixel, so the result is the same as drawing them.
    """
    width, lo, hi = tris.width, band.lo, band.hi
    ids = tris.ids if band.triangles is None else tuple(c[band.triangles] for c in tris.ids)
    if ids[0].size == 0:
        return _NO_FRAGMENTS
    box = _boxes(tris, band, ids)
    zbuf = np.full((hi - lo + 1) * width, _NO_KEY, dtype=np.int64)
    back = None
    if _hierarchical_z(tris, band, box):
        front, back = np.flatnonzero(box.keep & (box.area > 0)), np.flatnonzero(box.keep & (box.area < 0))
        passes = [front]
    else:
        passes = [np.flatnonzero(box.keep)]
    drawn = []
    while passes:
        setup = _setup(tris, band, box, ids, passes.pop())
        if setup is not None:
            np.minimum.at(zbuf, *_fragment_keys(tris, band, setup))
            drawn.append(setup.for_weights())
        if back is not None:
            passes.append(back[~_occluded(tris, band, box, ids, zbuf, back)])
            back = None
    # Freed before the weights are made, so that their arrays reuse this memory: fewer fresh
    # pages (page faults were ~15% of the frame's CPU time).
    del box, setup, ids
    if not drawn:
        return _NO_FRAGMENTS
    return _resolve(tris, band, zbuf, drawn)


#: The hierarchical z test's window (pixels per axis); smaller boxes are tested.
_HIZ = 4
_HIGH_WORD = 1 if sys.byteorder == "little" else 0  # of an int64 seen as two int32
#: Fewer back faces than this are drawn without the test (it would cost more than it saves).
_HIZ_MIN_BACK = 2000


class _Boxes:
    """Per-triangle window data of one band, in the band's triangle order."""


def _boxes(tris, band, ids):
    width, lo, hi = tris.width, band.lo, band.hi
    b = _Boxes()
    X0, X1, X2 = b.X = [tris.X.take(c) for c in ids]  # take(): faster than [] for 1-D gathers
    Y0, Y1, Y2 = b.Y = [tris.Y.take(c) for c in ids]
    b.area = np.multiply(X1 - X0, Y2 - Y0, dtype=np.int64) - np.multiply(X2 - X0, Y1 - Y0, dtype=np.int64)
    # Counter-clockwise in window coordinates (y up) is front-facing (GL_CCW).
    keep = b.area > 0 if tris.cull_backfaces else b.area != 0
    # Bounding box of the pixel centres (256 i + 128) the triangle can cover, then clamped to
    # the screen (i0, j0s: where the planes are anchored) and to the band.
    # (The arithmetic shift is the floor division by ONE = 2⁸, negative values included.)
    ib0 = (np.minimum(np.minimum(X0, X1), X2) - HALF + ONE - 1) >> SUBPIXEL_BITS
    ib1 = (np.maximum(np.maximum(X0, X1), X2) - HALF) >> SUBPIXEL_BITS
    jb0 = (np.minimum(np.minimum(Y0, Y1), Y2) - HALF + ONE - 1) >> SUBPIXEL_BITS
    jb1 = (np.maximum(np.maximum(Y0, Y1), Y2) - HALF) >> SUBPIXEL_BITS
    # Boxes under TILE pixels before any clamping keep every edge function within int32
    # (|E| ≤ 2 ((TILE + 1)·256)² < 2³¹); a box the screen or band clamped small can still
    # belong to a large triangle, whose edge functions need int64 (the tiled path).
    b.span = np.maximum(ib1 - ib0, jb1 - jb0)  # pixels per axis − 1 of the unclamped box
    b.small = b.span < TILE
    b.i0, i1 = np.maximum(ib0, 0), np.minimum(ib1, width - 1)
    b.j0s = np.maximum(jb0, 0)
    b.j0, j1 = np.maximum(jb0, lo), np.minimum(jb1, hi)
    keep &= (i1 >= b.i0) & (j1 >= b.j0)
    b.keep = keep
    b.nx, b.ny = i1 - b.i0 + 1, j1 - b.j0 + 1
    n_bins = len(_WINDOWS)
    b.shape_key = (np.where(b.small, _window_bins(b.nx), n_bins - 1) * n_bins
                   + _window_bins(b.ny)).astype(np.int16)  # small keys: an O(n) radix sort
    # Windows larger than the box need the box test only where the screen or band border
    # clamped it (elsewhere a centre outside the vertices' box is outside the triangle anyway).
    b.clamped = (i1 == width - 1) | (j1 == hi) | (b.i0 == 0) | (b.j0 == lo)
    return b


def _hierarchical_z(tris, band, box):
    """Whether to draw front faces first and test back faces against them (see
    :func:`rasterize_band`): not for log depth (not a plane in window space), and only with
    enough back faces and a band at least one test window tall."""
    return (not tris.cull_backfaces and tris.depth != "log" and band.hi - band.lo + 1 >= _HIZ
            and tris.width >= _HIZ and np.count_nonzero(box.area < 0) >= _HIZ_MIN_BACK)


def _occluded(tris, band, box, ids, zbuf, cand):
    """Which triangles ``cand`` (indices into the band's) cannot win any pixel against the
    keys in ``zbuf``: box within one _HIZ² window, and a key at every pixel of it smaller than
    the smallest key the triangle's fragments can have."""
    width, rows, s = tris.width, band.hi - band.lo + 1, _HIZ
    fits = box.span[cand] < s
    cand = cand[fits]
    z = [tris.value[c[cand]] for c in ids]
    # Fragment depths are the plane at pixel centres inside the triangle: between its corners'
    # depths, up to the plane's float64 round-off. A box of at most 4 centres per axis has its
    # corners < 6 pixels (6·256 units) apart, so |E_k| ≤ 2 (6·256)² and the x, y steps to a
    # centre ≤ 3·256·6·256: ~10 roundings of 2⁻⁵³ on sums below 2.1e7 err by < 2.4e-8 / area;
    # the margin is 40 times that. The float32 rounding after it is monotone. Depths must stay
    # > 0: a fragment at −0.0 would get an out-of-order key.
    margin = 1e-6 / np.abs(box.area[cand]) + 1e-12
    far_end = np.minimum(np.minimum(z[0], z[1]), z[2]) - margin
    if tris.depth == "reversed":
        near_end = np.minimum(np.maximum(np.maximum(z[0], z[1]), z[2]) + margin, 1.0)
        bound = 0x7FFFFFFF - near_end.astype(np.float32).view(np.int32)
    else:
        bound = np.maximum(far_end, 0.0).astype(np.float32).view(np.int32)
    # Largest key depth over each _HIZ² window (band rows top down, as zbuf), by two doublings
    # per axis; windows are anchored so they stay inside the band.
    # The keys' high 32-bit words, read in place (zbuf >> 32 without the two passes).
    top = zbuf.view(np.int32).reshape(rows, width, 2)[:, :, _HIGH_WORD]
    for step in (1, 2):
        top = np.maximum(top[:-step], top[step:])
    for step in (1, 2):
        top = np.maximum(top[:, :-step], top[:, step:])
    row0 = np.minimum(band.hi - (box.j0[cand] + box.ny[cand] - 1), rows - s)
    col0 = np.minimum(box.i0[cand], width - s)
    hidden = (far_end > 0.0) & (bound > top.reshape(-1).take(row0 * top.shape[1] + col0))
    out = np.zeros(fits.size, dtype=bool)
    out[np.flatnonzero(fits)[hidden]] = True
    return out


def _coarse_bins():
    """Per window shape: the shape it moves up to (2, 4 or 8 pixels per axis, or the same),
    that shape's pixel count, and the shapes that can move (tiled ones stay)."""
    n = len(_WINDOWS)
    up = [min((j for j, w in enumerate(_WINDOWS) if w >= size and w in (2, 4, 8)), default=i)
          for i, size in enumerate(_WINDOWS)]
    bins = np.arange(n * n)
    promoted = np.array([up[b // n] * n + up[b % n] for b in bins])
    area = np.array([_WINDOWS[p // n] * _WINDOWS[p % n] for p in promoted])
    movable = np.flatnonzero((promoted != bins) & (bins // n < n - 1) & (bins % n < n - 1))
    return bins, promoted, area, movable


_IDENTITY_BINS, _PROMOTED, _PROMOTED_AREA, _MOVABLE = _coarse_bins()
#: A sparse window shape moves up when that adds at most this many window pixels in all.
_COARSE_COST = 4096


def _promote_mask(counts):
    c = counts[_MOVABLE]
    return _MOVABLE[(c > 0) & (c * _PROMOTED_AREA[_MOVABLE] <= _COARSE_COST)]


class _Setup:
    """Sorted per-triangle raster data of one pass (see :func:`_setup`)."""

    _WEIGHTS = ("draw", "i0", "j0s", "e_exact", "step_x", "step_y", "inv_w")

    def for_weights(self):
        """Only what :func:`_resolve` reads (the rest is dropped)."""
        kept = _Setup()
        for name in self._WEIGHTS:
            setattr(kept, name, getattr(self, name))
        return kept


def _setup(tris, band, box, ids, subset):
    """Edge functions and depth planes of the band's triangles ``subset``, sorted by window
    shape so each shape is one contiguous slice; None when there are none."""
    if subset.size == 0:
        return None
    width, lo, hi = tris.width, band.lo, band.hi
    n_bins = len(_WINDOWS)
    key = box.shape_key[subset]
    counts = np.bincount(key, minlength=n_bins * n_bins)
    # Each window shape costs a dozen NumPy calls (~50 µs): a shape with few triangles is
    # cheaper evaluated in a coarser, larger window (any window covering the box gives the same
    # centres), so those move up to the next of 2, 4, 8 pixels per axis when that is cheap.
    promote = _promote_mask(counts)
    if promote.size:
        remap = _IDENTITY_BINS.copy()
        remap[promote] = _PROMOTED[promote]
        key = remap.take(key)
    order = np.argsort(key, kind="stable")
    sel = subset[order]
    s = _Setup()
    s.counts = counts if not promote.size else np.bincount(key, minlength=n_bins * n_bins)
    s.needs_box = np.bincount(key, weights=box.clamped[subset], minlength=n_bins * n_bins) > 0
    s.draw = sel if band.triangles is None else band.triangles[sel]  # index in draw order
    ids = [c.take(sel) for c in ids]
    X = [a.take(sel) for a in box.X]
    Y = [a.take(sel) for a in box.Y]
    value = [tris.value.take(c) for c in ids]
    s.inv_w = [tris.inv_w.take(c) for c in ids]
    area, s.i0, j0, s.j0s, s.nx, s.ny = (a.take(sel) for a in (box.area, box.i0, box.j0, box.j0s, box.nx, box.ny))
    # Rows the band cut off the bottom of the box (all zero when the band is the screen).
    s.below = j0 - s.j0s if lo > 0 else None
    # A clockwise (back-facing) triangle has all edge functions negative inside: reversing its
    # edge vectors makes them positive with the same corner weights, and the fill rule then
    # judges each edge in the direction a counter-clockwise triangle would run it.
    orient = np.sign(area)
    area = np.abs(area)

    # Edge k runs from corner a = k+1 to corner b = k+2 (opposite corner k):
    # E_k(p) = dx (py − ya) − dy (px − xa) > 0 inside; E_k / area is corner k's weight.
    # Computed edge by edge into rows of (3, R) arrays (out=: no (3, R) temporaries).
    R = sel.size
    dx, dy, s.e_exact = (np.empty((3, R), dtype=np.int64) for _ in range(3))
    px0 = s.i0 * ONE + HALF
    py0 = s.j0s * ONE + HALF
    tmp = np.empty(R, dtype=np.int64)
    for k, (a, b) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.subtract(X[b], X[a], out=dx[k])
        dx[k] *= orient
        np.subtract(Y[b], Y[a], out=dy[k])
        dy[k] *= orient
        np.multiply(dx[k], np.subtract(py0, Y[a], out=tmp), out=s.e_exact[k])  # at the screen box's
        s.e_exact[k] -= np.multiply(dy[k], np.subtract(px0, X[a], out=tmp), out=tmp)  # first centre
    # Top-left rule in this frame: an edge going down (dy < 0), or horizontal going right, owns
    # the pixel centres on it; the others need E > 0, i.e. E − 1 ≥ 0 in integers.
    owned = (dy < 0) | ((dy == 0) & (dx > 0))
    s.step_x = np.multiply(dy, -ONE)
    s.step_y = np.multiply(dx, ONE, out=dx)
    start = s.e_exact if s.below is None else s.e_exact + s.step_y * s.below  # at the band's first centre
    # Untiled windows hold small triangles only: int32 edge functions, half the memory traffic
    # in the per-pixel pass; int64 ones are made only for tiled windows.
    e32 = start.astype(np.int32)
    e32 += owned
    e32 -= 1
    s.small32 = [e32, s.step_x.astype(np.int32), s.step_y.astype(np.int32)]
    tiled = s.counts.reshape(n_bins, n_bins)
    s.e_start = start + owned - 1 if tiled[-1].any() or tiled[:, -1].any() else None

    # Depth (or 1/w for log depth) as a plane over window pixels, from the same edge functions:
    # Σ_k c_k value_k / area, summed left to right.
    inv_area = 1.0 / area.astype(np.float64)

    def plane(c):
        out = c[0] * value[0]
        out += c[1] * value[1]
        out += c[2] * value[2]
        out *= inv_area
        return out

    s.v0, s.vx, s.vy = plane(s.e_exact), plane(s.step_x), plane(s.step_y)
    s.base = (hi - s.j0s.astype(np.int64)) * width + s.i0  # band index of the plane's first pixel
    return s


def _fragment_keys(tris, band, s):
    """(band pixel index, z-buffer key) of every pixel centre the pass's triangles cover."""
    width = tris.width
    frag_tri, frag_x, frag_y = _covered_centres(s.counts, s.needs_box, s.nx, s.ny,
                                                (s.e_start, s.step_x, s.step_y), s.small32)
    tri = np.concatenate(frag_tri)
    fx = np.concatenate(frag_x)
    fy = np.concatenate(frag_y)
    if s.below is not None:
        fy += s.below[tri]  # rows from the plane's anchor
    # (base + fx) − fy·width and (v0 + fx·vx) + fy·vy, in place with take() gathers.
    pix = s.base.take(tri)
    pix += fx
    pix -= fy * width
    val = s.v0.take(tri)
    step = s.vx.take(tri)
    val += np.multiply(step, fx, out=step)
    step = s.vy.take(tri, out=step)
    val += np.multiply(step, fy, out=step)

    if tris.depth == "log":
        fc = 2.0 / np.log2(tris.far + 1.0)
        # Kemen per fragment: depth = log2(e) f_c / 2 with e = 1 + w, w = 1 / (1/w interpolated).
        z = np.log2(np.maximum(1e-6, 1.0 + 1.0 / val)) * (fc / 2.0)
    else:
        z = val
    z32 = np.clip(z, 0.0, 1.0, out=z).astype(np.float32)
    key = z32.view(np.int32).astype(np.int64)
    if tris.depth == "reversed":
        np.subtract(0x7FFFFFFF, key, out=key)  # GREATER: the largest depth gets the smallest key
    # Low bits: the triangle's draw order, so equal depths keep the first drawn (GL's LESS).
    key <<= 32
    key |= s.draw.take(tri)
    return pix, key


def _resolve(tris, band, zbuf, drawn):
    """Fragments of the keys that won the z-buffer: pixel, triangle, weights, depth."""
    width, height, hi = tris.width, tris.height, band.hi
    pixels = np.flatnonzero(zbuf != _NO_KEY)
    winner = zbuf[pixels]
    wbits = winner >> 32
    if tris.depth == "reversed":
        wbits = 0x7FFFFFFF - wbits
    depth = wbits.astype(np.int32).view(np.float32)

    # Perspective-correct weights at the visible pixel centres: E_k / w_k from the exact integer
    # edge functions, normalized (the area cancels).
    if len(drawn) == 1:
        s = drawn[0]
        draw, i0, j0s, e_exact, step_x, step_y = s.draw, s.i0, s.j0s, s.e_exact, s.step_x, s.step_y
        inv_w = s.inv_w
    else:
        cat = lambda name: np.concatenate([getattr(s, name) for s in drawn], axis=-1)  # noqa: E731
        draw, i0, j0s, e_exact, step_x, step_y = (cat(n) for n in ("draw", "i0", "j0s", "e_exact", "step_x", "step_y"))
        inv_w = [np.concatenate([s.inv_w[k] for s in drawn]) for k in range(3)]
    orig = winner & 0xFFFFFFFF  # draw order index
    rank = np.empty(int(draw.max()) + 1, dtype=np.int64)
    rank[draw] = np.arange(draw.size)
    r = rank[orig]
    col = pixels % width - i0.take(r)
    row = (hi - pixels // width) - j0s.take(r)
    persp = np.empty((3, pixels.size))
    e, term = np.empty(pixels.size, dtype=np.int64), np.empty(pixels.size, dtype=np.int64)
    for k in range(3):
        # int64 is exact; float64 is exact while |E| < 2⁵³ (all but guard-band-sized
        # triangles, which round at 1e-16 relative: far below what the weights need).
        e_exact[k].take(r, out=e)
        e += np.multiply(step_x[k].take(r, out=term), col, out=term)
        e += np.multiply(step_y[k].take(r, out=term), row, out=term)
        np.multiply(e, inv_w[k].take(r), out=persp[k])
    persp /= persp.sum(0)
    persp = persp.T
    if tris.clip_weights is not None:
        pieces = np.flatnonzero(orig >= tris.n_direct)
        if pieces.size:
            persp = persp.copy()
            persp[pieces] = np.einsum("ni,nij->nj", persp[pieces],
                                      tris.clip_weights[orig[pieces] - tris.n_direct])
    return Fragments(pixels + (height - 1 - hi) * width, tris.parent[orig], persp, depth)


def rasterize(clip, faces, width, height, *, zero_to_one=False, depth="standard", far=None,
              cull_backfaces=False):
    """Rasterize triangles given by clip-space corners.

    ``clip`` ``(V, 4)`` float64 clip coordinates, ``faces`` ``(T, 3)``. ``zero_to_one`` says
    whether the projection's NDC depth range is [0, 1] (else [−1, 1]). ``depth``: "standard"
    (LESS, cleared to 1), "reversed" (GREATER, cleared to 0) or "log" (Kemen's eq. 4.79 per
    pixel with the given ``far``; LESS, cleared to 1). Returns a :class:`Coverage`.
    """
    width, height = int(width), int(height)
    tris = prepare(clip, faces, width, height, zero_to_one=zero_to_one, depth=depth, far=far,
                   cull_backfaces=cull_backfaces)
    frags = rasterize_band(tris, Band(0, height - 1))
    depth_img = np.full((height, width), 0.0 if depth == "reversed" else 1.0, dtype=np.float32)
    depth_img.reshape(-1)[frags.pixels] = frags.depth
    return Coverage(frags.pixels, frags.triangle, frags.weights, depth_img, width, height)


def check_depth_mode(depth):
    if depth not in ("standard", "reversed", "log"):
        raise InputError(f"depth: expected 'standard', 'reversed' or 'log', got {depth!r}")
