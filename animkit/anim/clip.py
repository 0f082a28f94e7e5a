"""Animation clips: per-joint TRS keys and blend-shape weight channels, sampled at any time.

Translation, scale and blend-shape weights interpolate linearly; rotation by slerp (eq. 4.53)
or squad (eqs. 4.54–4.55). Before a time outside the keys the first key holds, after it the last.
Consecutive rotation keys that lie in opposite hemispheres (q and −q are the same rotation) are
aligned first, so interpolation never takes the long way round.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from animkit.errors import InputError
from animkit.math import quat

ROTATION_MODES = ("slerp", "squad")


def _channel(name, value, keys, width, *, fill=None):
    if value is None:
        return fill
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] != keys or a.shape[2] != width:
        raise InputError(f"{name}: expected shape ({keys}, J, {width}) (keys, joints, components), got {a.shape}")
    _check_finite(name, a, "key {}, joint {} is not finite")
    return a


def _check_finite(name, a, message):
    """InputError ``name: message`` with the first non-finite entry's leading indices."""
    if not np.isfinite(a).all():
        at = np.argwhere(~np.isfinite(a))[0, :message.count("{}")]
        raise InputError(f"{name}: " + message.format(*(int(i) for i in at)))


@dataclasses.dataclass(frozen=True, eq=False)
class Clip:
    """Keys of a skeletal animation (and its blend-shape weights), in seconds.

    Fields:
      times                (K,) float64 key times in seconds, strictly increasing (K ≥ 1)
      joint_names          tuple of J names of the joints the clip drives (matched by name to a
                           Skeleton; joints it does not name keep their rest transform)
      translations         (K, J, 3) float64
      rotations            (K, J, 4) float64 unit quaternions (x, y, z, w)
      scales               (K, J, 3) float64; None → ones
      blend_shape_names    tuple of S blend-shape channel names (may be empty)
      blend_shape_weights  (K, S) float64; None → (K, 0)

    Rotations are normalized on construction (a zero quaternion raises InputError).
    """

    times: np.ndarray
    joint_names: tuple
    translations: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray | None = None
    blend_shape_names: tuple = ()
    blend_shape_weights: np.ndarray | None = None

    def __post_init__(self):
        times = np.asarray(self.times, dtype=np.float64)
        if times.ndim != 1 or times.shape[0] < 1:
            raise InputError(f"times: expected a 1-D array of at least one key time, got shape {times.shape}")
        # Finite ends and strictly increasing keys prove every key finite (a NaN fails the
        # comparison): two NumPy calls; only a failure runs the tests that name the key.
        if not (math.isfinite(times[0]) and math.isfinite(times[-1]) and (times[1:] > times[:-1]).all()):
            if not np.isfinite(times).all():
                raise InputError(f"times: key {int(np.flatnonzero(~np.isfinite(times))[0])} is not finite")
            if times.shape[0] > 1 and not (np.diff(times) > 0).all():
                k = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
                raise InputError(f"times: expected strictly increasing key times, key {k} is {times[k]} after {times[k - 1]}")
        keys = times.shape[0]
        names = tuple(map(str, self.joint_names))
        t = _channel("translations", self.translations, keys, 3)
        r = _channel("rotations", self.rotations, keys, 4)
        s = _channel("scales", self.scales, keys, 3)
        s = np.ones_like(t) if s is None else s
        for field, a in (("translations", t), ("rotations", r), ("scales", s)):
            if a.shape[1] != len(names):
                raise InputError(f"{field}: {a.shape[1]} joints but joint_names has {len(names)}")
        norm = np.sqrt(np.einsum("...i,...i->...", r, r))  # np.linalg.norm's generic path costs 4x
        # r is finite, so its norms are finite or +inf (overflow); a zero norm is the smallest.
        if r.size and not norm.min() > 0:
            k, j = (int(i) for i in np.argwhere(norm == 0)[0])
            raise InputError(f"rotations: key {k}, joint {j} is the zero quaternion")
        r = r / norm[..., None]
        shape_names = tuple(map(str, self.blend_shape_names))
        if self.blend_shape_weights is None:
            w = np.zeros((keys, len(shape_names)))
        else:
            w = np.asarray(self.blend_shape_weights, dtype=np.float64)
        if w.shape != (keys, len(shape_names)):
            raise InputError(
                f"blend_shape_weights: expected shape ({keys}, {len(shape_names)}) (keys, channels), got {w.shape}"
            )
        if self.blend_shape_weights is not None:  # zeros need no test
            _check_finite("blend_shape_weights", w, "key {}, channel {} is not finite")
        set_ = object.__setattr__
        for field, value in (("times", times), ("joint_names", names), ("translations", t), ("rotations", r),
                             ("scales", s), ("blend_shape_names", shape_names), ("blend_shape_weights", w)):
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
            set_(self, field, value)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def sample(self, times, *, rotation="slerp") -> "Clip":
        """The clip evaluated at ``times`` (seconds, any order, 0-D or 1-D), as a Clip whose keys
        are those times. ``rotation`` is "slerp" or "squad"."""
        t, translations, rotations, scales, weights = self.sample_arrays(times, rotation=rotation)
        return self._with(t, translations, rotations, scales, weights)

    def sample_arrays(self, times, *, rotation="slerp"):
        """``(times (F,), translations (F, J, 3), rotations (F, J, 4), scales (F, J, 3),
        blend_shape_weights (F, S))`` at ``times``: what :meth:`sample` returns, as bare arrays
        (no Clip is built, so nothing is validated again; evaluation calls this)."""
        if rotation not in ROTATION_MODES:
            raise InputError(f"rotation: expected one of {ROTATION_MODES}, got {rotation!r}")
        t = _sample_times(times)
        keys = self.times.shape[0]
        rot = self._aligned_rotations
        exact = self._key_rows(t)
        if exact is not None:
            return t, self.translations[exact], rot[exact], self.scales[exact], self.blend_shape_weights[exact]
        i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, keys - 2)
        s = np.clip((t - self.times[i]) / (self.times[i + 1] - self.times[i]), 0.0, 1.0)

        def lerp(a, s_):
            return a[i] + s_ * (a[i + 1] - a[i])

        s3 = s[:, None, None]
        if rotation == "slerp":
            r = quat.slerp(rot[i], rot[i + 1], s[:, None])
        else:
            prev = np.concatenate([rot[:1], rot[:-1]])
            nxt = np.concatenate([rot[1:], rot[-1:]])
            tangents = quat.squad_tangent(prev, rot, nxt)
            r = quat.squad(rot[i], rot[i + 1], tangents[i], tangents[i + 1], s[:, None])
        return t, lerp(self.translations, s3), r, lerp(self.scales, s3), lerp(self.blend_shape_weights, s[:, None])

    def key_indices(self, times):
        """``(F,)`` int64 index of the key at each of ``times`` (seconds) when the clip's value
        there is a key's exactly — every time is a key time, or the clip has one key — else None.

        Both slerp and squad pass through their keys, so a bake at the clip's own time codes
        needs no interpolation: evaluation then reads the keys (or :meth:`sample_arrays`
        gathers them)."""
        return self._key_rows(_sample_times(times))

    def _key_rows(self, t):
        keys = self.times.shape[0]
        if keys == 1:
            return np.zeros(t.shape[0], dtype=np.int64)
        if t.shape == self.times.shape and (t == self.times).all():
            return np.arange(keys)  # the clip's own key times (a bake's usual request)
        exact = np.minimum(np.searchsorted(self.times, t), keys - 1)
        return exact if (self.times[exact] == t).all() else None

    @functools.cached_property
    def _aligned_rotations(self):
        # Keys are immutable: align their hemispheres once, not on every sample.
        r = aligned_rotations(self.rotations)
        r.flags.writeable = False
        return r

    def _with(self, times, translations, rotations, scales, weights):
        return Clip(times, self.joint_names, translations, rotations, scales, self.blend_shape_names, weights)


def _sample_times(times):
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    if t.ndim != 1 or not np.isfinite(t).all():
        raise InputError(f"times: expected finite sample times of shape (F,), got shape {t.shape}")
    return t


def aligned_rotations(rotations) -> np.ndarray:
    """Flip the sign of rotation keys ``(K, J, 4)`` so each lies in the hemisphere of the key
    before it (same rotations, shortest interpolation paths; squad needs this)."""
    r = np.asarray(rotations, dtype=np.float64)
    if r.shape[0] < 2:
        return r
    dots = np.einsum("kjc,kjc->kj", r[1:], r[:-1])
    flips = np.concatenate([np.ones((1,) + dots.shape[1:]), np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)])
    return r * flips[..., None]
