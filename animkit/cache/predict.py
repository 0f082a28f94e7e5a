"""Integer predictors: spatial (over the traversal) and temporal (over the frames of a group).

Each predictor is an encoder/decoder pair sharing one prediction function, as Draco does: the
encoder subtracts the prediction from values it knows, the decoder adds it back level by level,
so both compute exactly the same integers. Formulas are normative (data_formats/akc.md
§Prediction). Arrays are *rank-major*, ``(V, n, D)`` int64 with axis 0 in the traversal's decoding
order (so gathering a neighbour copies one contiguous row of all its frames) and D coordinates;
the mode arrays give one predictor per axis.

With the compiled kernels (animkit/native/_codec.c) the same formulas run rank by rank in C, a
whole group's frames per call (ranks are sorted by level, so every rank reads only earlier ones);
the NumPy code below, level by level, is the reference they are tested against bit for bit.
"""

import functools

import numpy as np

from animkit import native

#: The compiled kernels (animkit/native/_codec.c), or None: every function here then runs its
#: NumPy path, which stays the reference (tests require the two to be bit-equal).
_native = native.load("_codec")

# Spatial modes.
SPATIAL_NONE = 0           # prediction 0
SPATIAL_AVERAGE = 1        # rounded mean of the neighbours of earlier levels
SPATIAL_PARALLELOGRAM = 2  # rounded mean of a + b - c over complete parallelograms, else AVERAGE
SPATIAL_RIGID = 3          # motion only: carried along with the adjacent triangles (RigidMotion)
SPATIAL_MODES = (SPATIAL_NONE, SPATIAL_AVERAGE, SPATIAL_PARALLELOGRAM)
MOTION_SPATIAL_MODES = SPATIAL_MODES + (SPATIAL_RIGID,)
SPATIAL_NAMES = {SPATIAL_NONE: "none", SPATIAL_AVERAGE: "average", SPATIAL_PARALLELOGRAM: "parallelogram",
                 SPATIAL_RIGID: "rigid"}

# Temporal orders: 0 = each frame on its own, 1 = previous frame, 2 = linear extrapolation of the
# last motion. Combined with a spatial mode on the result: (1, PARALLELOGRAM) is the
# parallelogram of the motion.
TEMPORAL_ORDERS = (0, 1, 2)
TEMPORAL_NAMES = {0: "intra", 1: "previous", 2: "extrapolate"}


def rounded_mean(total, count):
    """floor((2·total + count) / (2·count)): the mean rounded half up, exact on integers."""
    return (2 * total + count) // (2 * count)


class _Segments:
    """Summing entries into rows: entry e goes to row ``keys[e] - offset`` (keys sorted).

    The segment boundaries are fixed by the traversal, so they are found once, not per call.
    """

    def __init__(self, keys, size, offset=0):
        self.size = size
        self.starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]]) if keys.size else keys[:0]
        self.rows = keys[self.starts] - offset
        # One entry per row, every row present: the sums are the values themselves.
        self.identity = keys.size == size and self.starts.size == size

    def __call__(self, values):
        if self.identity:
            return values
        out = np.zeros((self.size,) + values.shape[1:], dtype=np.int64)
        if self.starts.size:
            out[self.rows] = np.add.reduceat(values, self.starts, axis=0)
        return out


class _Means:
    """rounded_mean(total, count) row by row, with the common counts 1 and 2 done without division."""

    def __init__(self, count):
        self.two = np.flatnonzero(count == 2)
        self.many = np.flatnonzero(count > 2)
        self.many_count = count[self.many]

    def __call__(self, total):
        # Rows with count 0 have total 0 and stay 0; count 1 is the total itself.
        if self.two.size:
            total[self.two] = (total[self.two] + 1) >> 1
        if self.many.size:
            c = self.many_count.reshape((-1,) + (1,) * (total.ndim - 1))
            total[self.many] = rounded_mean(total[self.many], c)
        return total


class _Entries:
    """One list of predictor entries (sorted by rank), sliced by level."""

    def __init__(self, rank, columns, traversal):
        self.rank = rank
        self.columns = columns
        self.count = np.bincount(rank, minlength=traversal.vertex_count)
        self.level = np.searchsorted(rank, traversal.level_starts)
        self.means = _Means(self.count)
        self.segments = _Segments(rank, traversal.vertex_count)
        starts = traversal.level_starts
        self.level_means = [_Means(self.count[starts[i]:starts[i + 1]]) for i in range(starts.size - 1)]
        self.level_segments = [
            _Segments(rank[self.level[i]:self.level[i + 1]], int(starts[i + 1] - starts[i]), int(starts[i]))
            for i in range(starts.size - 1)]

    def values(self, z, a=None, b=None):
        cols = [c[a:b] for c in self.columns]
        out = z[cols[0]]
        if len(cols) == 3:  # parallelogram a + b - c
            out += z[cols[1]]
            out -= z[cols[2]]
        return out

    def all(self, z):
        return self.means(self.segments(self.values(z)))

    def at_level(self, z, level, s, e):
        a, b = self.level[level], self.level[level + 1]
        return self.level_means[level](self.level_segments[level](self.values(z, a, b)))


class SpatialTables:
    """Predictor lists of a Traversal, grouped for fast evaluation; computed once per file.

    ``average`` holds every (vertex, earlier neighbour) pair; ``parallelogram`` every complete
    parallelogram; ``fallback`` the neighbour pairs of vertices that have no parallelogram, which
    is all the PARALLELOGRAM mode needs of the average.
    """

    def __init__(self, traversal):
        t = traversal
        self.t = t
        # The lists in CSR form for the compiled kernels (no copies of the compiled build's arrays).
        self.lists = tuple(np.ascontiguousarray(c, dtype=np.int64)
                           for c in (t.nbr_ptr, t.nbr_other, t.par_ptr, t.par_a, t.par_b, t.par_c))
        self.has_parallelogram = np.diff(self.lists[2]) > 0
        self.order = np.ascontiguousarray(t.order, dtype=np.int64)

    # The NumPy path's per-level groupings, built only when that path runs.
    @functools.cached_property
    def average(self):
        t = self.t
        return _Entries(t.nbr_rank, (t.nbr_other,), t)

    @functools.cached_property
    def parallelogram(self):
        t = self.t
        return _Entries(t.par_rank, (t.par_a, t.par_b, t.par_c), t)

    @functools.cached_property
    def fallback(self):
        t = self.t
        lonely = ~self.has_parallelogram[t.nbr_rank]
        return _Entries(t.nbr_rank[lonely], (t.nbr_other[lonely],), t)

    def rigid_gather(self, level):
        """Ranks (a..., b..., c...) of the parallelograms of ``level`` (None: of all levels), for
        one gather per level."""
        cache = self.__dict__.setdefault("_rigid_gather", {})
        if level not in cache:
            t, lv = self.t, self.parallelogram.level
            a, b = (0, t.par_rank.size) if level is None else (lv[level], lv[level + 1])
            cache[level] = np.concatenate([t.par_a[a:b], t.par_b[a:b], t.par_c[a:b]])
        return cache[level]

    def predict(self, z, modes):
        """Prediction of every vertex from ``z`` (V, n, D) itself (the encoder knows all of it)."""
        if _native is not None:
            return z - self.residuals(z, modes)
        return self._predict(z, tuple(int(m) for m in modes), self.average.all, self.parallelogram.all,
                             self.fallback.all)

    @staticmethod
    def _predict(z, modes, average, parallelogram, fallback):
        if modes == (modes[0],) * len(modes):  # one mode for every axis: no per-axis copies
            if modes[0] == SPATIAL_AVERAGE:
                return average(z)
            if modes[0] == SPATIAL_PARALLELOGRAM:
                # Vertices without a parallelogram have a zero parallelogram mean and vice versa.
                return parallelogram(z) + fallback(z)
            return np.zeros(z.shape, dtype=np.int64)
        pred = np.zeros(z.shape, dtype=np.int64)
        if SPATIAL_AVERAGE in modes:
            avg = average(z)
            for axis, mode in enumerate(modes):
                if mode == SPATIAL_AVERAGE:
                    pred[..., axis] = avg[..., axis]
        if SPATIAL_PARALLELOGRAM in modes:
            par = parallelogram(z) + fallback(z)
            for axis, mode in enumerate(modes):
                if mode == SPATIAL_PARALLELOGRAM:
                    pred[..., axis] = par[..., axis]
        return pred

    def residuals(self, z, modes):
        """Encoder: ``z`` (V, n, D) minus its prediction, per axis mode."""
        if _native is not None:
            z = np.ascontiguousarray(z, dtype=np.int64)
            out = np.empty(z.shape, dtype=np.int64)
            _native.spatial(z, out, self.lists, z.shape[1], z.shape[2], modes, modes, False)
            return out
        return z - self.predict(z, modes)

    def reconstruct(self, residuals, modes):
        """Decoder: rebuild ``z`` level by level; each level reads only earlier levels."""
        modes = tuple(int(m) for m in modes)
        t = self.t
        z = np.array(residuals, dtype=np.int64, copy=True, order="C")
        if all(m == SPATIAL_NONE for m in modes):
            return z
        if _native is not None:  # rank by rank in one compiled pass: a rank reads only earlier ones
            _native.spatial(z, z, self.lists, z.shape[1], z.shape[2], modes, modes, True)
            return z
        for level in range(1, t.level_count):
            s, e = int(t.level_starts[level]), int(t.level_starts[level + 1])
            z[s:e] += self._predict(
                z[s:e], modes,
                lambda _: self.average.at_level(z, level, s, e),
                lambda _: self.parallelogram.at_level(z, level, s, e),
                lambda _: self.fallback.at_level(z, level, s, e))
        return z


def temporal_forward(x, orders, picks=None):
    """Frames 1..n-1 of ``x`` (V, n, D) as temporal residual sources (V, n-1, D), per axis order;
    with ``picks`` (sorted motion indices) only those columns, reading only the frames they need."""
    if _native is not None and x.shape[1] >= 2:
        x = np.ascontiguousarray(x, dtype=np.int64)
        picks = np.arange(x.shape[1] - 1) if picks is None else picks
        picks = np.ascontiguousarray(picks, dtype=np.int64)
        out = np.empty((x.shape[0], picks.size, x.shape[2]), dtype=np.int64)
        if picks.size:
            _native.temporal_forward(x, x.shape[1], tuple(int(k) for k in orders), picks, out)
        return out
    if picks is not None:
        picks = np.asarray(picks)
        cur = x[:, picks]
        motion = x[:, picks + 1] - cur
        if all(k == 1 for k in orders):
            return motion
        before = cur - x[:, np.maximum(picks - 1, 0)]  # 0 where the pick is the first motion frame
        out = np.empty(motion.shape, dtype=np.int64)
        for axis, k in enumerate(orders):
            out[..., axis] = (cur[..., axis] + motion[..., axis] if k == 0 else
                              motion[..., axis] if k == 1 else motion[..., axis] - before[..., axis])
        return out
    if all(k == 1 for k in orders):
        return np.diff(x, axis=1)
    out = np.empty((x.shape[0], x.shape[1] - 1, x.shape[2]), dtype=np.int64)
    for axis, k in enumerate(orders):
        xa = x[..., axis]
        if k == 0:
            out[..., axis] = xa[:, 1:]
        elif k == 1:
            out[..., axis] = np.diff(xa, axis=1)
        else:
            motion = np.diff(xa, axis=1)
            out[:, :1, axis] = motion[:, :1]
            out[:, 1:, axis] = np.diff(motion, axis=1)
    return out


def temporal_inverse(first, y, orders):
    """Decoder: frames 1..n-1 from frame 0 ``first`` (V, D) and ``y`` (V, n-1, D): cumulative sums."""
    out = np.empty(y.shape, dtype=np.int64)
    for axis, k in enumerate(orders):
        ya = y[..., axis]
        if k == 0:
            out[..., axis] = ya
        elif k == 1:
            out[..., axis] = first[:, None, axis] + np.cumsum(ya, axis=1)
        else:
            out[..., axis] = first[:, None, axis] + np.cumsum(np.cumsum(ya, axis=1), axis=1)
    return out


#: Rigid predictions are clamped to ±2^24 before conversion so a near-degenerate keyframe
#: triangle (huge coefficients) can neither overflow nor produce non-integers.
RIGID_CLAMP = float(1 << 24)


def _cross(u, v):
    # Written out so the operation order (and so every rounding) is the spec's, on any platform.
    return np.stack([u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1],
                     u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
                     u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]], axis=-1)


def _dot(u, v):
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def _triangle_frame(pa, pb, pc):
    """Edges e1 = b - a, e2 = c - a and the normal scaled to length sqrt|e1 x e2| (0 if degenerate)."""
    e1, e2 = pb - pa, pc - pa
    m = _cross(e1, e2)
    length = np.sqrt(np.sqrt(_dot(m, m)))
    e3 = m / np.where(length > 0, length, 1.0)[..., None]
    return e1, e2, e3, length


class RigidMotion:
    """Mode 3: predict v in frame t by carrying its keyframe position along with each adjacent
    decoded triangle (a, b, c) of its parallelograms, in that triangle's local frame.

    Exact (up to rounding) when the patch moves rigidly or scales uniformly, whatever the
    rotation, which the parallelogram of the motion is not: it leaves (R - I) times the local
    curvature. Coefficients come from the keyframe only, so every frame of a level is predicted
    at once. Formulas: data_formats/akc.md §Rigid motion.
    """

    def __init__(self, tables, keyframe):
        t = tables.t
        self.tables = tables
        x0 = keyframe.astype(np.float64)  # (V, 3)
        e1, e2, e3, length = _triangle_frame(x0[t.par_a], x0[t.par_b], x0[t.par_c])
        d = x0[t.par_rank] - x0[t.par_a]
        valid = length > 0
        det = np.where(valid, _dot(e1, _cross(e2, e3)), 1.0)
        self.coef = np.stack([_dot(d, _cross(e2, e3)) / det, _dot(e1, _cross(d, e3)) / det,
                              _dot(e1, _cross(e2, d)) / det], axis=-1)  # (E, 3)
        self.valid = valid
        self.all_valid = bool(valid.all())
        self.valid_f = valid.astype(np.float64)[:, None, None]
        self.count = np.bincount(t.par_rank[valid], minlength=t.vertex_count)
        self.keyframe = keyframe

    def _entries(self, x, gather, a, b):
        """Rounded, clamped predictions (E, n, 3) int64 of parallelograms a:b (0 for unusable
        triangles) from the frames ``x`` (V, n, 3); ``gather`` holds the entries' ranks
        (a..., b..., c...), so one gather and one conversion read every triangle. The spec's
        binary64 operations in its order, in place where possible."""
        count = b - a
        # binary64 as the spec says: integer products would overflow (and differ) for big triangles.
        g = x[gather].astype(np.float64)            # (3E, n, 3)
        pa = g[:count]
        edges = g[count:].reshape((2, count) + g.shape[1:])
        edges -= pa
        e1, e2 = edges[0], edges[1]                 # e1 = b - a, e2 = c - a
        m = np.empty_like(pa)
        for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            np.multiply(e1[..., j], e2[..., k], out=m[..., i])
            m[..., i] -= e1[..., k] * e2[..., j]    # m = e1 x e2
        length = m[..., 0] * m[..., 0]
        length += m[..., 1] * m[..., 1]
        length += m[..., 2] * m[..., 2]             # m.m left to right
        np.sqrt(length, out=length)
        np.sqrt(length, out=length)
        # m.m is an integer (products of integers), so length > 0 means length >= 1.
        np.maximum(length, 1.0, out=length)
        m /= length[..., None]                      # e3 (0 where m = 0)
        c = self.coef[a:b, None, :]                 # alpha, beta, gamma
        p = c[..., 0:1] * e1
        p += pa
        t = c[..., 1:2] * e2
        p += t
        np.multiply(c[..., 2:3], m, out=t)
        p += t                                      # ((a + alpha e1) + beta e2) + gamma e3
        np.rint(p, out=p)
        np.clip(p, -RIGID_CLAMP, RIGID_CLAMP, out=p)
        if not self.all_valid:
            p *= self.valid_f[a:b]
        return p.astype(np.int64)

    def _predict(self, x, s, e, par, nbr, par_sum, gather):
        """Predictions of ranks s:e in every frame of ``x`` (V, n, 3) from earlier levels."""
        count = self.count[s:e]
        total = par_sum(self._entries(x, gather, *par))
        if count.size and count.min() == count.max() == 1:
            return total  # one usable triangle each: the mean is the value itself
        pred = rounded_mean(total, np.maximum(count, 1)[:, None, None])
        lonely = np.flatnonzero(count == 0)
        if lonely.size:
            pred[lonely] = self._fallback(x, s + lonely, nbr)
        return pred

    def _fallback(self, x, ranks, nbr):
        """No usable triangle: keyframe position plus the neighbours' mean motion since the
        keyframe, for the (sorted) ``ranks`` only; ``nbr`` bounds their neighbour entries."""
        t = self.tables.t
        r, others = t.nbr_rank[nbr[0]:nbr[1]], t.nbr_other[nbr[0]:nbr[1]]
        keep = np.isin(r, ranks)
        others = others[keep]
        total = _Segments(np.searchsorted(ranks, r[keep]), ranks.size)(x[others] - self.keyframe[others, None, :])
        ncount = self.tables.average.count[ranks]
        moved = rounded_mean(total, np.maximum(ncount, 1)[:, None, None])
        return self.keyframe[ranks, None, :] + np.where(ncount[:, None, None] > 0, moved, 0)

    def predict_all(self, x):
        """Predictions (V, n, 3) of every rank in every frame of ``x`` (the encoder's view)."""
        t, tables = self.tables.t, self.tables
        return self._predict(x, 0, x.shape[0], (0, t.par_rank.size), (0, t.nbr_rank.size),
                             tables.parallelogram.segments, tables.rigid_gather(None))

    def reconstruct(self, y, orders):
        """Decoder: frames (V, n, 3) from the keyframe and the temporal residuals ``y`` (V, n-1, 3)."""
        t, tables = self.tables.t, self.tables
        x = np.empty((y.shape[0], y.shape[1] + 1, 3), dtype=np.int64)
        x[:, 0] = self.keyframe
        # E_t - E_0 (orders 1, 2) or E_t (order 0) does not depend on the predictions: one pass.
        walked = temporal_inverse(np.zeros((y.shape[0], 3), dtype=np.int64), y, orders)
        anchored = np.array([k > 0 for k in orders])
        for level in range(t.level_count):
            s, e = int(t.level_starts[level]), int(t.level_starts[level + 1])
            par = (tables.parallelogram.level[level], tables.parallelogram.level[level + 1])
            nbr = (tables.average.level[level], tables.average.level[level + 1])
            pred = self._predict(x, s, e, par, nbr, tables.parallelogram.level_segments[level],
                                 tables.rigid_gather(level))
            # Only frames 1.. are unknown; frame 0's prediction error e_0 anchors the sums.
            e0 = self.keyframe[s:e] - pred[:, 0]
            out = x[s:e, 1:]
            np.add(pred[:, 1:], walked[s:e], out=out)
            out += np.where(anchored, e0, 0)[:, None, :]
        return x


#: Below this many vertex-frames a group is coded on one thread: starting threads (tens of
#: microseconds) would cost more than they save on the rest.
MIN_THREADED_VERTEX_FRAMES = 16384


#: The compiled kernels use at most this many threads (as _codec.c's MAX_THREADS).
MAX_KERNEL_THREADS = 64


def kernel_threads(threads, vertex_frames):
    """The threads worth using on ``vertex_frames`` of work (the results never depend on it)."""
    return min(threads, MAX_KERNEL_THREADS) if vertex_frames >= MIN_THREADED_VERTEX_FRAMES else 1


def rigid_errors(tables, x, *, threads=1):
    """The encoder's rigid-motion prediction errors ``x - pred`` (V, n, 3) of a group's frames
    ``x``, coefficients from its keyframe: one compiled pass (its frames split between
    ``threads`` threads; the values do not depend on it), or RigidMotion (the reference)."""
    if _native is not None:
        x = np.ascontiguousarray(x, dtype=np.int64)
        pred = np.empty(x.shape, dtype=np.int64)
        threads = kernel_threads(threads, x.shape[0] * x.shape[1])
        if _native.rigid_predict_all(x, pred, tables.lists, x.shape[1], threads):
            return x - pred
    return x - RigidMotion(tables, x[:, 0]).predict_all(x)  # values beyond 2^53 (never grid indices)
