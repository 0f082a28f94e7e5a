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
"""

import dataclasses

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


def _outcodes(c, planes):
    """Bit i set where a clip-space point is outside plane i (the six clip planes, then
    x > w, x < −w, y > w, y < −w); bit 10 for non-finite points."""
    x, y, z, w = (np.ascontiguousarray(c[..., i]) for i in range(4))
    code = np.zeros(c.shape[:-1], dtype=np.int32)
    with np.errstate(invalid="ignore"):
        for i in range(_N_CLIP):
            a = planes[i]
            code |= ((a[0] * x + a[1] * y + a[2] * z + a[3] * w) < 0).astype(np.int32) << i
        for i, out in enumerate((x > w, x < -w, y > w, y < -w)):
            code |= out.astype(np.int32) << (_N_CLIP + i)
    code |= (~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & np.isfinite(w))).astype(np.int32) << 10
    return code


def _to_window(c, width, height, zero_to_one):
    """Window x, y (fixed point, int64), window z and 1/w of clip-space points (..., 4)."""
    inv_w = 1.0 / c[..., 3]
    xw = (c[..., 0] * inv_w + 1.0) * (width / 2.0)
    yw = (c[..., 1] * inv_w + 1.0) * (height / 2.0)
    zn = c[..., 2] * inv_w
    zw = zn if zero_to_one else 0.5 * zn + 0.5
    with np.errstate(invalid="ignore"):
        X = np.rint(xw * ONE)
        Y = np.rint(yw * ONE)
    # Non-finite values (only in triangles that are skipped) must not poison the int cast.
    X = np.where(np.isfinite(X), X, 0).astype(np.int64)
    Y = np.where(np.isfinite(Y), Y, 0).astype(np.int64)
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


def rasterize(clip, faces, width, height, *, zero_to_one=False, depth="standard", far=None,
              cull_backfaces=False):
    """Rasterize triangles given by clip-space corners.

    ``clip`` ``(V, 4)`` float64 clip coordinates, ``faces`` ``(T, 3)``. ``zero_to_one`` says
    whether the projection's NDC depth range is [0, 1] (else [−1, 1]). ``depth``: "standard"
    (LESS, cleared to 1), "reversed" (GREATER, cleared to 0) or "log" (Kemen's eq. 4.79 per
    pixel with the given ``far``; LESS, cleared to 1). Returns a :class:`Coverage`.

    Per-triangle data is kept as one 1-D array per corner (structure of arrays): NumPy gathers
    and arithmetic on 1-D arrays are several times faster than on (T, 3) rows.
    """
    width, height = int(width), int(height)
    clip = np.asarray(clip, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    z_low = 0.0 if zero_to_one else -1.0
    clear = 0.0 if depth == "reversed" else 1.0
    depth_img = np.full((height, width), clear, dtype=np.float32)
    empty = Coverage(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)),
                     depth_img, width, height)
    if faces.shape[0] == 0:
        return empty
    corner_ids = [np.ascontiguousarray(faces[:, k]) for k in range(3)]

    # Guard band: |window coordinate| ≤ 2^20 pixels keeps edge functions (2^28)² below 2^63.
    guard = float(2 ** 21) / max(width, height) - 1.0
    planes = _clip_planes(z_low, guard)
    # Classify vertices once, triangles by their corners' outcodes: all outside one plane →
    # culled; some outside a clip plane → clipped; NaN anywhere → skipped.
    code = _outcodes(clip, planes)
    c0, c1, c2 = (code[ids] for ids in corner_ids)
    both = c0 & c1 & c2
    either = c0 | c1 | c2
    live = ((both & _CULL_MASK) == 0) & ((either & _NON_FINITE) == 0)
    crossing = live & ((either & ((1 << _N_CLIP) - 1)) != 0)
    direct = np.flatnonzero(live & ~crossing)

    per_vertex = _to_window(clip, width, height, zero_to_one)  # X, Y, z_w, 1/w
    direct_ids = [ids[direct] for ids in corner_ids]
    fields = [[a[ids] for ids in direct_ids] for a in per_vertex]
    parent = direct
    weights = None
    if crossing.any():
        idx = np.flatnonzero(crossing)
        c, wts, p = clip[faces[idx]], np.broadcast_to(np.eye(3), (idx.size, 3, 3)).copy(), idx
        for k in range(_N_CLIP):
            if (c @ planes[k] < 0).any():
                c, wts, p = _clip_against(c, wts, p, planes[k])
        clipped = _to_window(c, width, height, zero_to_one)
        fields = [[np.concatenate([f[k], a[:, k]]) for k in range(3)] for f, a in zip(fields, clipped)]
        parent = np.concatenate([parent, p])
        weights = np.concatenate([np.broadcast_to(np.eye(3), (direct.size, 3, 3)), wts])
    (X0, X1, X2), (Y0, Y1, Y2) = fields[0], fields[1]
    if X0.size == 0:
        return empty

    area = (X1 - X0) * (Y2 - Y0) - (X2 - X0) * (Y1 - Y0)
    # Counter-clockwise in window coordinates (y up) is front-facing (GL_CCW).
    keep = area > 0 if cull_backfaces else area != 0
    # Bounding box of the pixel centres (256 i + 128) the triangle can cover.
    i0 = np.maximum((np.minimum(np.minimum(X0, X1), X2) - HALF + ONE - 1) // ONE, 0)
    i1 = np.minimum((np.maximum(np.maximum(X0, X1), X2) - HALF) // ONE, width - 1)
    j0 = np.maximum((np.minimum(np.minimum(Y0, Y1), Y2) - HALF + ONE - 1) // ONE, 0)
    j1 = np.minimum((np.maximum(np.maximum(Y0, Y1), Y2) - HALF) // ONE, height - 1)
    keep &= (i1 >= i0) & (j1 >= j0)
    nx, ny = i1 - i0 + 1, j1 - j0 + 1
    # Sort the surviving triangles by window shape, so each shape is one contiguous slice.
    n_bins = len(_WINDOWS)
    shape_key = np.where(keep, _window_bins(nx) * n_bins + _window_bins(ny), n_bins * n_bins)
    shape_key = shape_key.astype(np.int16)  # small keys: a stable sort is an O(n) radix sort
    counts = np.bincount(shape_key, minlength=n_bins * n_bins + 1)[:-1]
    # Windows larger than the box need the box test only where the screen border clamped it
    # (elsewhere a centre outside the vertices' box is outside the triangle anyway).
    clamped = keep & ((i1 == width - 1) | (j1 == height - 1) | (i0 == 0) | (j0 == 0))
    needs_box = np.bincount(shape_key, weights=clamped, minlength=n_bins * n_bins + 1)[:-1] > 0
    sel = np.argsort(shape_key, kind="stable")[: counts.sum()]
    if sel.size == 0:
        return empty
    X = [a[sel] for a in fields[0]]
    Y = [a[sel] for a in fields[1]]
    value = [a[sel] for a in (fields[3] if depth == "log" else fields[2])]
    inv_w = [a[sel] for a in fields[3]]
    area, i0, j0, nx, ny = area[sel], i0[sel], j0[sel], nx[sel], ny[sel]
    # A clockwise (back-facing) triangle has all edge functions negative inside: reversing its
    # edge vectors makes them positive with the same corner weights, and the fill rule then
    # judges each edge in the direction a counter-clockwise triangle would run it.
    orient = np.sign(area)
    area = np.abs(area)

    # Edge k runs from corner k+1 to corner k+2 (opposite corner k):
    # E_k(p) = dx (py − ya) − dy (px − xa) > 0 inside; E_k / area is corner k's weight.
    # The three edges are stacked as (3, R) arrays so each step below is one NumPy call.
    Xs, Ys = np.stack(X), np.stack(Y)
    a_idx, b_idx = [1, 2, 0], [2, 0, 1]
    dx = (Xs[b_idx] - Xs[a_idx]) * orient
    dy = (Ys[b_idx] - Ys[a_idx]) * orient
    # Top-left rule in this frame: an edge going down (dy < 0), or horizontal going right, owns
    # the pixel centres on it; the others need E > 0, i.e. E − 1 ≥ 0 in integers.
    bias = ((dy < 0) | ((dy == 0) & (dx > 0))).astype(np.int64) - 1
    px0 = i0 * ONE + HALF
    py0 = j0 * ONE + HALF
    e_exact = dx * (py0 - Ys[a_idx]) - dy * (px0 - Xs[a_idx])  # at the window's first centre
    e_start = e_exact + bias
    step_x = -dy * ONE
    step_y = dx * ONE
    # Boxes under TILE pixels keep every edge function within int32 (|E| ≤ 2 (TILE·256)² < 2³¹):
    # half the memory traffic in the per-pixel pass.
    small32 = [a.astype(np.int32) for a in (e_start, step_x, step_y)]

    # Depth (or 1/w for log depth) as a plane over window pixels, from the same edge functions.
    inv_area = 1.0 / area.astype(np.float64)
    vals = np.stack(value)
    e_exact_f, step_x_f, step_y_f = (a.astype(np.float64) for a in (e_exact, step_x, step_y))
    v0 = (e_exact_f * vals).sum(0) * inv_area
    vx = (step_x_f * vals).sum(0) * inv_area
    vy = (step_y_f * vals).sum(0) * inv_area
    base = (height - 1 - j0) * width + i0  # image index of the window's first pixel

    frag_tri, frag_x, frag_y = _covered_centres(counts, needs_box, nx, ny, (e_start, step_x, step_y), small32)
    tri = np.concatenate(frag_tri)
    if tri.size == 0:
        return empty
    fx = np.concatenate(frag_x)
    fy = np.concatenate(frag_y)
    pix = base[tri] + fx - fy * width
    val = v0[tri] + fx * vx[tri] + fy * vy[tri]

    if depth == "log":
        fc = 2.0 / np.log2(far + 1.0)
        # Kemen per fragment: depth = log2(e) f_c / 2 with e = 1 + w, w = 1 / (1/w interpolated).
        z = np.log2(np.maximum(1e-6, 1.0 + 1.0 / val)) * (fc / 2.0)
    else:
        z = val
    z32 = np.clip(z, 0.0, 1.0).astype(np.float32)
    bits = z32.view(np.int32).astype(np.int64)
    if depth == "reversed":
        bits = 0x7FFFFFFF - bits  # GREATER: the largest depth gets the smallest key
    # Low bits: the triangle's draw order, so equal depths keep the first drawn (GL's LESS).
    key = (bits << 32) | sel[tri]
    zbuf = np.full(width * height, _NO_KEY, dtype=np.int64)
    np.minimum.at(zbuf, pix, key)
    pixels = np.flatnonzero(zbuf != _NO_KEY)
    winner = zbuf[pixels]
    wbits = winner >> 32
    if depth == "reversed":
        wbits = 0x7FFFFFFF - wbits
    depth_img.reshape(-1)[pixels] = wbits.astype(np.int32).view(np.float32)

    # Perspective-correct weights at the visible pixel centres: E_k / w_k from the exact integer
    # edge functions, normalized (the area cancels).
    orig = winner & 0xFFFFFFFF  # raster index before sorting
    rank = np.empty(int(sel.max()) + 1, dtype=np.int64)
    rank[sel] = np.arange(sel.size)
    r = rank[orig]
    col = pixels % width - i0[r]
    row = (height - 1 - pixels // width) - j0[r]
    persp = np.empty((3, pixels.size))
    for k in range(3):
        # float64 is exact while |E| < 2⁵³ (all but guard-band-sized triangles, which round
        # at 1e-16 relative: far below what the weights need).
        e = e_exact_f[k][r] + col * step_x_f[k][r] + row * step_y_f[k][r]
        persp[k] = e * inv_w[k][r]
    persp /= persp.sum(0)
    persp = persp.T
    if weights is not None:
        persp = np.einsum("ni,nij->nj", persp, weights[orig])
    return Coverage(pixels, parent[orig], persp, depth_img, width, height)


def check_depth_mode(depth):
    if depth not in ("standard", "reversed", "log"):
        raise InputError(f"depth: expected 'standard', 'reversed' or 'log', got {depth!r}")
