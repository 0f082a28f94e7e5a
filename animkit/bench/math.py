"""`animkit bench math`: quaternion kernels against SciPy's Rotation / Slerp, same run, same inputs.

Times ``from_matrix``, ``to_matrix``, ``multiply`` and ``slerp`` on 1e6 inputs (1e5 with
``quick``) and measures both libraries' accuracy against an extended-precision reference. The
longdouble reference functions below are also what ``tests/math`` measures against, so the
bench and the tests agree on what "error" means.

Fairness: SciPy is timed on prebuilt ``Rotation`` objects where it has them (its
``from_quat`` normalization is not counted), which favours SciPy. For slerp, SciPy's ``Slerp``
interpolates a key sequence; animkit does the same work (locate each time's segment with
``searchsorted``, then slerp the segment's keys), timed against SciPy's construction + call,
with the call alone reported as well.
"""

import numpy as np

from animkit.bench import Table, median_time

LD = np.longdouble

#: The issue's goal: animkit at least as fast as SciPy on each operation (ratio ≥ 1).
GOAL_RATIO = 1.0


# --- extended-precision reference (80-bit longdouble on x86-64: eps 1.1e-19) -----------------


def ld_normalize(q):
    q = np.asarray(q, LD)
    return q / np.sqrt((q * q).sum(-1, keepdims=True))


def ld_conjugate(q):
    q = np.array(q, LD)
    q[..., :3] *= -1
    return q


def ld_multiply(p, q):
    p, q = np.asarray(p, LD), np.asarray(q, LD)
    px, py, pz, pw = np.moveaxis(p, -1, 0)
    qx, qy, qz, qw = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy + py * qw + pz * qx - px * qz,
        pw * qz + pz * qw + px * qy - py * qx,
        pw * qw - px * qx - py * qy - pz * qz,
    ], axis=-1)


def ld_from_axis_angle(axis, angle):
    """Unit quaternion in longdouble of ``angle`` about ``axis`` (normalized in longdouble)."""
    axis = np.asarray(axis, LD)
    axis = axis / np.sqrt((axis * axis).sum(-1, keepdims=True))
    half = np.asarray(angle, LD)[..., None] / 2
    shape = np.broadcast_shapes(axis.shape[:-1] + (1,), half.shape)
    return np.concatenate([axis * np.sin(half), np.broadcast_to(np.cos(half), shape)], axis=-1)


def ld_to_matrix(q):
    """Eq. 4.46 in longdouble of a unit quaternion."""
    x, y, z, w = np.moveaxis(np.asarray(q, LD), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def ld_slerp(q, r, t):
    """Eq. 4.53 in longdouble along the shortest arc."""
    q, r = ld_normalize(q), ld_normalize(r)
    r = np.where(((q * r).sum(-1) < 0)[..., None], -r, r)
    phi = 2 * np.arctan2(np.sqrt(((q - r) ** 2).sum(-1)), np.sqrt(((q + r) ** 2).sum(-1)))
    t = np.asarray(t, LD)
    sin_phi = np.sin(np.where(phi > 0, phi, 1))
    a = np.where(phi > 0, np.sin((1 - t) * phi) / sin_phi, 1 - t)
    b = np.where(phi > 0, np.sin(t * phi) / sin_phi, t)
    return a[..., None] * q + b[..., None] * r


def rotation_angle_error(q, q_ref):
    """Angle (radians, float64) of the rotation taking ``q_ref`` to ``q``; sign-insensitive.

    ``2 atan2(|r_v|, |r_w|)`` of the relative quaternion ``r = q q_ref*``: unlike ``acos`` it
    resolves angles down to 1e-19 instead of 1e-8.
    """
    r = ld_multiply(ld_normalize(q), ld_conjugate(ld_normalize(q_ref)))
    nv = np.sqrt((r[..., :3] ** 2).sum(-1))
    return (2 * np.arctan2(nv, np.abs(r[..., 3]))).astype(np.float64)


def matrix_angle_error(m, m_ref):
    """``‖m − m_ref‖_F / √2``: the angle of a small rotation between them (and any skew)."""
    d = np.asarray(m, LD) - np.asarray(m_ref, LD)
    return (np.sqrt((d * d).sum((-2, -1)) / 2)).astype(np.float64)


# --- the benchmark -----------------------------------------------------------------------------


def _random_unit_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _near_half_turns(rng, n):
    """Rotations within 1e-7 rad of 180° (trace ≈ −1): where trace-based conversions fail."""
    return ld_from_axis_angle(rng.normal(size=(n, 3)), LD(np.pi) - rng.uniform(0, 1e-7, n).astype(LD))


def _timed_pair(ours, theirs, repeat):
    """Best of three interleaved median timings of each, so load swings hit both alike."""
    mine, other = [], []
    for _ in range(3):
        mine.append(median_time(ours, repeat=repeat))
        if theirs is not None:
            other.append(median_time(theirs, repeat=repeat))
    return min(mine), (min(other) if other else None)


def _segment_slerp(quat, keys, key_times, times):
    """animkit's equivalent of ``Slerp(key_times, keys)(times)``: locate, then slerp."""
    i = np.clip(np.searchsorted(key_times, times, side="right") - 1, 0, len(key_times) - 2)
    u = (times - key_times[i]) / (key_times[i + 1] - key_times[i])
    return quat.slerp(keys[i], keys[i + 1], u)


def run(*, data_dir, quick, report):
    from animkit.math import quat

    try:
        from scipy.spatial.transform import Rotation, Slerp
    except ImportError:
        Rotation = Slerp = None

    n = 100_000 if quick else 1_000_000
    sample = 10_000 if quick else 100_000  # accuracy is measured on this many inputs
    repeat = 3
    rng = np.random.default_rng(2024)
    q_ref = _random_unit_quats(rng, n)
    p_ref = _random_unit_quats(rng, n)
    q, p = q_ref.copy(), p_ref.copy()
    m = ld_to_matrix(q_ref).astype(np.float64)
    half_ref = _near_half_turns(rng, n)
    m_half = ld_to_matrix(half_ref).astype(np.float64)
    s = slice(0, sample)

    table = report.add(Table(
        f"math: animkit.math.quat vs SciPy Rotation/Slerp ({n:,} inputs)",
        ["operation", "inputs", "animkit ms", "SciPy ms", "SciPy / animkit", "goal met",
         "animkit max error (rad)", "SciPy max error (rad)"],
    ))

    def add(name, inputs, ours, theirs, err_ours, err_theirs):
        t_ours, t_theirs = _timed_pair(ours, theirs, repeat)
        ratio = t_theirs / t_ours if t_theirs else None
        table.add(
            name, inputs, 1e3 * t_ours, "n/a" if t_theirs is None else 1e3 * t_theirs,
            "n/a" if ratio is None else ratio,
            "n/a" if ratio is None else ("yes" if ratio >= GOAL_RATIO else "no"),
            err_ours(), "n/a" if err_theirs is None else err_theirs(),
        )

    sp = Rotation is not None
    r_q = Rotation.from_quat(q) if sp else None
    r_p = Rotation.from_quat(p) if sp else None

    for label, mats, ref in (("random rotations", m, q_ref), ("within 1e-7 rad of 180°", m_half, half_ref)):
        add(
            "from_matrix", label,
            lambda mats=mats: quat.from_matrix(mats),
            (lambda mats=mats: Rotation.from_matrix(mats)) if sp else None,
            lambda mats=mats, ref=ref: rotation_angle_error(quat.from_matrix(mats[s]), ref[s]).max(),
            (lambda mats=mats, ref=ref: rotation_angle_error(Rotation.from_matrix(mats[s]).as_quat(), ref[s]).max()) if sp else None,
        )
    # The exact rotation each float64 input represents (eq. 4.46 of the longdouble-normalized q):
    # eq. 4.46 on the input itself would favour formulas that skip normalization.
    m_exact = ld_to_matrix(ld_normalize(q_ref[s]))
    add(
        "to_matrix", "random unit quaternions (SciPy: prebuilt Rotation.as_matrix)",
        lambda: quat.to_matrix(q), (lambda: r_q.as_matrix()) if sp else None,
        lambda: matrix_angle_error(quat.to_matrix(q[s]), m_exact).max(),
        (lambda: matrix_angle_error(r_q[s].as_matrix(), m_exact).max()) if sp else None,
    )
    if sp:
        # Array in, array out on both sides: SciPy normalizes in from_quat what eq. 4.45's
        # s = 2/n(q)² normalizes in animkit.
        add(
            "to_matrix", "same, SciPy from_quat + as_matrix (array to array)",
            lambda: quat.to_matrix(q), lambda: Rotation.from_quat(q).as_matrix(),
            lambda: matrix_angle_error(quat.to_matrix(q[s]), m_exact).max(),
            lambda: matrix_angle_error(Rotation.from_quat(q[s]).as_matrix(), m_exact).max(),
        )
    pq_exact = ld_multiply(p_ref[s], q_ref[s])
    add(
        "multiply", "random unit quaternions",
        lambda: quat.multiply(p, q), (lambda: r_p * r_q) if sp else None,
        lambda: rotation_angle_error(quat.multiply(p[s], q[s]), pq_exact).max(),
        (lambda: rotation_angle_error((r_p[s] * r_q[s]).as_quat(), pq_exact).max()) if sp else None,
    )

    # A key sequence of n + 1 rotations at integer times, queried once inside every segment.
    keys = np.concatenate([q, p[:1]])
    key_times = np.arange(n + 1, dtype=np.float64)
    times = key_times[:-1] + rng.uniform(0, 1, n)
    u = times - key_times[:-1]
    slerp_exact = ld_slerp(keys[:-1][s], keys[1:][s], u[s])
    r_keys = Rotation.from_quat(keys) if sp else None
    add(
        "slerp", "key sequence, 1 query per segment (SciPy: Slerp() + call)",
        lambda: _segment_slerp(quat, keys, key_times, times),
        (lambda: Slerp(key_times, r_keys)(times)) if sp else None,
        lambda: rotation_angle_error(_segment_slerp(quat, keys, key_times, times[s]), slerp_exact).max(),
        (lambda: rotation_angle_error(Slerp(key_times, r_keys)(times[s]).as_quat(), slerp_exact).max()) if sp else None,
    )
    if sp:
        built = Slerp(key_times, r_keys)
        add(
            "slerp", "same, SciPy's call only (construction not timed)",
            lambda: _segment_slerp(quat, keys, key_times, times), lambda: built(times),
            lambda: rotation_angle_error(_segment_slerp(quat, keys, key_times, times[s]), slerp_exact).max(),
            lambda: rotation_angle_error(built(times[s]).as_quat(), slerp_exact).max(),
        )

    table.notes += [
        "SciPy / animkit > 1 means animkit is faster; both run in this process on the same float64 inputs, "
        "times are the best of three medians, animkit and SciPy timed in turn.",
        f"Errors: max over the first {sample:,} inputs against a longdouble (80-bit) reference; rotations as "
        "the angle of the relative quaternion, to_matrix as ||dM||_F / sqrt(2).",
        "SciPy is timed on prebuilt Rotation objects (its from_quat normalization is not counted).",
    ]
    if not sp:
        table.notes.append("SciPy is not installed (pip install 'animkit[bench]'): only animkit was timed.")
