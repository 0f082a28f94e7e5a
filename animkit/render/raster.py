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
- Per-pixel work is binned: each triangle is evaluated over a fixed window of 1, 2, 4, 8 or 16
  pixels per axis matching its bounding box (larger boxes are split into 16 × 16 tiles), one
  vectorized pass per window shape. Visibility is one ``np.minimum.at`` over int64 keys that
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
_WINDOWS = (1, 2, 4, 8, 16)
_NO_KEY = np.iinfo(np.int64).max


@dataclasses.dataclass(frozen=True)
class Coverage:
    """What the rasterizer saw at each visible pixel (row 0 at the top of the image).

    ``pixels``: linear indices ``row * width + column`` of the covered pixels; ``triangle``: the
    index (row of ``faces``) of the visible triangle there; ``weights``: ``(n, 3)`` float64
    perspective-correct barycentric weights of that triangle's three corners at the pixel
    centre; ``screen_weights``: the same without perspective correction (for depth-like values);
    ``depth``: ``(H, W)`` float32 window depth, the clear value where nothing was drawn.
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
    """Planes (a · c ≥ 0 inside) in clip space: the depth range and the guard band."""
    return np.array([
        [0.0, 0.0, 1.0, -z_low],  # z ≥ z_low · w (near plane, or far when reversed)
        [0.0, 0.0, -1.0, 1.0],    # z ≤ w
        [-1.0, 0.0, 0.0, guard], [1.0, 0.0, 0.0, guard],
        [0.0, -1.0, 0.0, guard], [0.0, 1.0, 0.0, guard],
    ])


def _window_sizes(n):
    """Smallest window of _WINDOWS covering n pixels (TILE and tiling beyond)."""
    return np.minimum(1 << np.ceil(np.log2(np.maximum(n, 1))).astype(np.int64), TILE)


def rasterize(clip, faces, width, height, *, zero_to_one=False, depth="standard", far=None,
              cull_backfaces=False):
    """Rasterize triangles given by clip-space corners.

    ``clip`` ``(V, 4)`` float64 clip coordinates, ``faces`` ``(T, 3)``. ``zero_to_one`` says
    whether the projection's NDC depth range is [0, 1] (else [−1, 1]). ``depth``: "standard"
    (LESS, cleared to 1), "reversed" (GREATER, cleared to 0) or "log" (Kemen's eq. 4.79 per
    pixel with the given ``far``; LESS, cleared to 1). Returns a :class:`Coverage`.
    """
    width, height = int(width), int(height)
    clip = np.asarray(clip, dtype=np.float64)
    faces = np.asarray(faces)
    z_low = 0.0 if zero_to_one else -1.0
    clear = 0.0 if depth == "reversed" else 1.0
    depth_img = np.full((height, width), clear, dtype=np.float32)
    empty = Coverage(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)),
                     depth_img, width, height)
    if faces.shape[0] == 0:
        return empty

    corners = clip[faces]  # (T, 3, 4)
    finite = np.isfinite(corners).all(axis=(1, 2))
    # Guard band: |window coordinate| ≤ 2^20 pixels keeps edge functions (2^28)² below 2^63.
    guard = float(2 ** 21) / max(width, height) - 1.0
    planes = _clip_planes(z_low, guard)
    dist = corners @ planes.T  # (T, 3, 6)
    outside = dist < 0
    # Frustum culling: all three corners outside the same plane (x and y at ±w as well).
    xy = corners[..., :2]
    w = corners[..., 3:4]
    culled = outside.all(axis=1).any(axis=1) | (xy > w).all(axis=1).any(axis=1) | (xy < -w).all(axis=1).any(axis=1)
    live = finite & ~culled
    crossing = live & outside.any(axis=(1, 2))
    direct = np.flatnonzero(live & ~crossing)

    tri_c = corners[direct]
    parent = direct
    weights = None
    if crossing.any():
        idx = np.flatnonzero(crossing)
        c, wts, p = corners[idx], np.broadcast_to(np.eye(3), (idx.size, 3, 3)).copy(), idx
        for k in range(planes.shape[0]):
            if (c @ planes[k] < 0).any():
                c, wts, p = _clip_against(c, wts, p, planes[k])
        tri_c = np.concatenate([tri_c, c])
        parent = np.concatenate([parent, p])
        weights = np.concatenate([np.broadcast_to(np.eye(3), (direct.size, 3, 3)), wts])
    if tri_c.shape[0] == 0:
        return empty

    # Viewport: NDC → window (y up, origin at the first row written), then 8-bit fixed point.
    inv_w = 1.0 / tri_c[..., 3]
    xw = (tri_c[..., 0] * inv_w + 1.0) * (width / 2.0)
    yw = (tri_c[..., 1] * inv_w + 1.0) * (height / 2.0)
    zn = tri_c[..., 2] * inv_w
    zw = zn if zero_to_one else 0.5 * zn + 0.5
    X = np.rint(xw * ONE).astype(np.int64)
    Y = np.rint(yw * ONE).astype(np.int64)

    area = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (X[:, 2] - X[:, 0]) * (Y[:, 1] - Y[:, 0])
    # Counter-clockwise in window coordinates (y up) is front-facing (GL_CCW).
    keep = area > 0 if cull_backfaces else area != 0
    # Bounding box of the pixel centres (256 i + 128) the triangle can cover.
    i0 = np.maximum((X.min(1) - HALF + ONE - 1) // ONE, 0)
    i1 = np.minimum((X.max(1) - HALF) // ONE, width - 1)
    j0 = np.maximum((Y.min(1) - HALF + ONE - 1) // ONE, 0)
    j1 = np.minimum((Y.max(1) - HALF) // ONE, height - 1)
    keep &= (i1 >= i0) & (j1 >= j0)
    sel = np.flatnonzero(keep)
    if sel.size == 0:
        return empty
    X, Y, area, zw, inv_w = X[sel], Y[sel], area[sel], zw[sel], inv_w[sel]
    i0, i1, j0, j1 = i0[sel], i1[sel], j0[sel], j1[sel]
    # Back faces (when drawn): swap two corners so every triangle is counter-clockwise.
    flip = area < 0
    order = np.where(flip[:, None], [0, 2, 1], [0, 1, 2])
    rows = np.arange(sel.size)[:, None]
    X, Y, zw, inv_w = X[rows, order], Y[rows, order], zw[rows, order], inv_w[rows, order]
    area = np.abs(area)

    # Edge k runs from corner k+1 to corner k+2 (opposite corner k):
    # E_k(p) = dx (py − ya) − dy (px − xa) > 0 inside; E_k / area is corner k's weight.
    a_idx, b_idx = [1, 2, 0], [2, 0, 1]
    xa, ya, xb, yb = X[:, a_idx], Y[:, a_idx], X[:, b_idx], Y[:, b_idx]
    dx, dy = xb - xa, yb - ya
    # Top-left rule in this frame: an edge going down (dy < 0), or horizontal going right, owns
    # the pixel centres on it; the others need E > 0, i.e. E − 1 ≥ 0 in integers.
    bias = np.where((dy < 0) | ((dy == 0) & (dx > 0)), 0, -1)
    px0 = (i0 * ONE + HALF)[:, None]
    py0 = (j0 * ONE + HALF)[:, None]
    e0 = dx * (py0 - ya) - dy * (px0 - xa) + bias  # (R, 3) at the window's first centre
    step_x = -dy * ONE
    step_y = dx * ONE

    # Depth (or 1/w for log depth) as a plane over window pixels, from the same edge functions.
    area_f = area.astype(np.float64)
    value = inv_w if depth == "log" else zw
    e_exact = (e0 - bias).astype(np.float64)
    v0 = (e_exact * value).sum(1) / area_f
    vx = (step_x * value).sum(1) / area_f
    vy = (step_y * value).sum(1) / area_f

    nx, ny = i1 - i0 + 1, j1 - j0 + 1
    bx, by = _window_sizes(nx), _window_sizes(ny)
    frag_pix, frag_tri, frag_val = [], [], []
    for wx in _WINDOWS:
        for wy in _WINDOWS:
            group = np.flatnonzero((bx == wx) & (by == wy))
            if group.size == 0:
                continue
            tx = (nx[group] + wx - 1) // wx
            ty = (ny[group] + wy - 1) // wy
            tiles = tx * ty
            t = np.repeat(group, tiles)
            # Tile origin (in pixels) of every (triangle, tile) pair.
            first = np.repeat(np.cumsum(tiles) - tiles, tiles)
            k = np.arange(t.size) - first
            tx_rep = np.repeat(tx, tiles)
            ox = (k % tx_rep) * wx
            oy = (k // tx_rep) * wy
            offx = np.arange(wx)
            offy = np.arange(wy)
            cx = ox[:, None] + offx  # (m, wx) pixel offset from i0
            cy = oy[:, None] + offy  # (m, wy)
            # Inside test: all three biased edge functions and the two box limits ≥ 0, folded
            # into one sign check by OR-ing (negative iff any operand is negative).
            acc = None
            for e in range(3):
                ex = e0[t, e][:, None] + cx * step_x[t, e][:, None]
                ey = cy * step_y[t, e][:, None]
                term = ex[:, None, :] + ey[:, :, None]
                acc = term if acc is None else acc | term
            acc |= ((i1[t] - i0[t])[:, None] - cx)[:, None, :]
            acc |= ((j1[t] - j0[t])[:, None] - cy)[:, :, None]
            m_idx, yy, xx = np.nonzero(acc >= 0)
            tri = t[m_idx]
            col = i0[tri] + cx[m_idx, xx]
            row_up = j0[tri] + cy[m_idx, yy]
            val = v0[tri] + cx[m_idx, xx] * vx[tri] + cy[m_idx, yy] * vy[tri]
            frag_pix.append((height - 1 - row_up) * width + col)
            frag_tri.append(tri)
            frag_val.append(val)
    pix = np.concatenate(frag_pix)
    tri = np.concatenate(frag_tri)
    val = np.concatenate(frag_val)
    if pix.size == 0:
        return empty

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
    key = (bits << 32) | tri
    zbuf = np.full(width * height, _NO_KEY, dtype=np.int64)
    np.minimum.at(zbuf, pix, key)
    pixels = np.flatnonzero(zbuf != _NO_KEY)
    winner = zbuf[pixels]
    r = winner & 0xFFFFFFFF
    wbits = winner >> 32
    if depth == "reversed":
        wbits = 0x7FFFFFFF - wbits
    depth_img.reshape(-1)[pixels] = wbits.astype(np.int32).view(np.float32)

    # Perspective-correct weights at the visible pixel centres (float64 from the exact edges).
    row_up = height - 1 - pixels // width
    col = pixels % width
    px = col * ONE + HALF
    py = row_up * ONE + HALF
    e = dx[r] * (py[:, None] - ya[r]) - dy[r] * (px[:, None] - xa[r])
    lam = e.astype(np.float64) / area_f[r][:, None]
    persp = lam * inv_w[r]
    persp /= persp.sum(1, keepdims=True)
    # Undo the corner swap of back faces, then map clipped corners to the original ones.
    unswapped = np.empty_like(persp)
    np.put_along_axis(unswapped, order[r], persp, axis=1)
    orig = sel[r]
    if weights is not None:
        unswapped = np.einsum("ni,nij->nj", unswapped, weights[orig])
    return Coverage(pixels, parent[orig], unswapped, depth_img, width, height)


def check_depth_mode(depth):
    if depth not in ("standard", "reversed", "log"):
        raise InputError(f"depth: expected 'standard', 'reversed' or 'log', got {depth!r}")
