"""A joint hierarchy and its evaluation: local → world → skinning transforms (RTR4 eq. 4.59).

Conventions (data_formats/README.md): column vectors, ``(..., 4, 4)`` float64 affine matrices,
a child's world transform is ``world[parent] @ local[child]``. The skinning transform of joint
``i`` at time ``t`` is ``B_i(t) M_i⁻¹``: it takes a point of the bind pose (world space) to the
posed world position.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from animkit import native
from animkit.anim.clip import ROTATION_MODES
from animkit.errors import InputError
from animkit.math import xform

_native = native.load("_pose")


def _matrices(name, value, count):
    m = np.asarray(value, dtype=np.float64)
    if m.shape != (count, 4, 4):
        raise InputError(f"{name}: expected shape ({count}, 4, 4) (one matrix per joint), got {m.shape}")
    if not np.isfinite(m).all():
        joint = int(np.argwhere(~np.isfinite(m))[0, 0])
        raise InputError(f"{name}: joint {joint} has a non-finite matrix entry")
    return m


def topological_order(parents) -> np.ndarray:
    """A permutation ``order`` with every parent before its children (roots first, input order
    kept among siblings' levels). Raises InputError for bad parent indices and cycles."""
    parents = np.asarray(parents)
    if parents.ndim != 1 or (parents.size and parents.dtype.kind not in "iu"):
        raise InputError(f"parents: expected a 1-D integer array (-1 for a root), got {parents.dtype} {parents.shape}")
    count = parents.shape[0]
    listed = parents.tolist()
    # Parents already precede their children (UsdSkel requires it of every valid asset): one
    # pass over the joints proves every index valid (-1 ≤ p < j), gives each depth, and there
    # can be no cycle. Any other order takes the vectorized checks below.
    depth = []
    for j, p in enumerate(listed):
        if not -1 <= p < j:
            break
        depth.append(depth[p] + 1 if p >= 0 else 0)
    else:
        return np.argsort(np.array(depth, dtype=np.int64), kind="stable")
    parents = parents.astype(np.int64)
    bad = np.flatnonzero((parents < -1) | (parents >= count) | (parents == np.arange(count)))
    if bad.size:
        j = int(bad[0])
        raise InputError(
            f"parents: joint {j} has parent {int(parents[j])}; expected -1 (root) or another joint "
            f"index in [0, {count})"
        )
    # Depth by repeated parent lookup, one vectorized step per level: a joint whose ancestor
    # chain is longer than the joint count sits on a cycle.
    depth = np.zeros(count, dtype=np.int64)
    ancestor = parents.copy()
    for _ in range(count):
        alive = ancestor >= 0
        if not alive.any():
            break
        depth[alive] += 1
        ancestor[alive] = parents[ancestor[alive]]
    else:
        if count and (ancestor >= 0).any():
            j = int(np.flatnonzero(ancestor >= 0)[0])
            raise InputError(f"parents: joint {j} is on a cycle of parent links (no root above it)")
    return np.argsort(depth, kind="stable")


class _BoundedMemo(dict):
    """A dict that forgets everything once it holds ``limit`` entries (callers that pass ever
    new ``joints`` must not grow it without bound)."""

    limit = 64

    def __setitem__(self, key, value):
        if len(self) >= self.limit:
            self.clear()
        super().__setitem__(key, value)


@dataclasses.dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy, sorted so that every parent precedes its children.

    Construct it in any joint order: ``Skeleton(names, parents, bind_transforms,
    rest_transforms)`` sorts the joints topologically. ``order[i]`` is the *input* index of the
    stored joint ``i`` (so stored = input[order]); ``input_to_sorted[j]`` maps an input joint
    index ``j`` to its stored index — use it to remap influence indices given in the input order.

    Fields (after sorting):
      names            tuple of J joint names (unique; USD joint paths work)
      parents          (J,) int64, -1 for roots, ``parents[i] < i``
      bind_transforms  (J, 4, 4) float64 M_i: the joint's *world-space* transform in the bind pose
      rest_transforms  (J, 4, 4) float64: the joint's *local* (parent-relative) transform used
                       for joints an animation does not drive
      order            (J,) int64 permutation from input order, see above
      input_to_sorted  (J,) int64 inverse permutation
    """

    names: tuple
    parents: np.ndarray
    bind_transforms: np.ndarray
    rest_transforms: np.ndarray
    order: np.ndarray = dataclasses.field(init=False)
    input_to_sorted: np.ndarray = dataclasses.field(init=False)

    def __post_init__(self):
        names = tuple(map(str, self.names))
        count = len(names)
        if len(set(names)) != count:
            seen = set()
            dup = next(n for n in names if n in seen or seen.add(n))
            raise InputError(f"names: joint name {dup!r} appears more than once")
        parents = np.asarray(self.parents)
        if parents.shape != (count,):
            raise InputError(f"parents: expected shape ({count},) (one per joint name), got {parents.shape}")
        order = topological_order(parents)
        bind = _matrices("bind_transforms", self.bind_transforms, count)
        rest = _matrices("rest_transforms", self.rest_transforms, count)
        # Joint loops in Python: a skeleton's few joints cost less than NumPy calls on them.
        order_list = order.tolist()
        inverse = [0] * count
        for i, j in enumerate(order_list):
            inverse[j] = i
        listed = parents.tolist()
        input_to_sorted = np.array(inverse, dtype=np.int64)
        parents = np.array([inverse[listed[j]] if listed[j] >= 0 else -1 for j in order_list], dtype=np.int64)
        set_ = object.__setattr__
        set_(self, "names", tuple(names[i] for i in order_list))
        set_(self, "parents", parents)
        # C order whatever the input's layout (USD's matrices arrive as transposed views).
        set_(self, "bind_transforms", np.ascontiguousarray(bind[order]))
        set_(self, "rest_transforms", np.ascontiguousarray(rest[order]))
        set_(self, "order", order.astype(np.int64, copy=False))
        set_(self, "input_to_sorted", input_to_sorted)
        for a in (self.parents, self.bind_transforms, self.rest_transforms, self.order, self.input_to_sorted):
            a.flags.writeable = False

    @property
    def joint_count(self) -> int:
        return len(self.names)

    def index(self, name) -> int:
        """Stored index of the joint called ``name`` (InputError if there is none)."""
        try:
            return self._index_of[name]
        except KeyError:
            raise InputError(f"joint name: {name!r} is not a joint of this skeleton") from None

    @functools.cached_property
    def _index_of(self):
        # name → stored index, built once (a clip's joints are looked up on every evaluation).
        return {n: i for i, n in enumerate(self.names)}

    def world_transforms(self, local, *, joints=None) -> np.ndarray:
        """World transforms ``(..., J, 4, 4)`` from local ones ``(..., J, 4, 4)`` (stored order).

        One matrix product per joint over all leading (frame) axes. With ``joints`` (a boolean
        mask or index array) only those joints and their ancestors are evaluated; the others are
        left as NaN so that using them by mistake shows.
        """
        local = np.asarray(local, dtype=np.float64)
        count = self.joint_count
        if local.shape[-3:] != (count, 4, 4):
            raise InputError(f"local: expected shape (..., {count}, 4, 4), got {local.shape}")
        needed = self.ancestors_closure(joints)
        # Joint-major work arrays: each joint's (..., 4, 4) block is contiguous, so every product
        # writes in place (matmul out=) instead of allocating and then copying a strided slice.
        local_j = np.moveaxis(local, -3, 0)
        world = np.full(local_j.shape, np.nan)
        parents = self.parents.tolist()
        for j in np.flatnonzero(needed).tolist():
            p = parents[j]
            if p < 0:
                world[j] = local_j[j]
            else:
                np.matmul(world[p], local_j[j], out=world[j])
        return np.moveaxis(world, 0, -3)

    def skinning_transforms(self, world, *, joints=None) -> np.ndarray:
        """``B_i(t) M_i⁻¹`` (eq. 4.59) from world transforms ``(..., J, 4, 4)``.

        Joints outside ``joints`` (when given) are left NaN: they influence no vertex.
        """
        world = np.asarray(world, dtype=np.float64)
        inv_bind = self._inverse_bind
        if joints is None:
            return world @ inv_bind
        used = self._mask(joints)
        out = np.full(world.shape, np.nan)
        out[..., used, :, :] = world[..., used, :, :] @ inv_bind[used]
        return out

    @functools.cached_property
    def _inverse_bind(self):
        # M_i⁻¹ is fixed per skeleton: invert once, not on every evaluation.
        inv = xform.affine_inverse(self.bind_transforms)
        inv.flags.writeable = False
        return inv

    def ancestors_closure(self, joints=None) -> np.ndarray:
        """Boolean mask of ``joints`` (mask or indices; None = all) plus all their ancestors."""
        return np.array(self._closure_modes(joints), dtype=bool)

    def _closure_modes(self, joints):
        """Per joint, as a list: 2 in ``joints``, 1 an ancestor of them only, 0 neither."""
        # Python lists: this walk indexes single entries.
        mode = [2 if m else 0 for m in self._mask(joints).tolist()]
        parents = self.parents.tolist()
        for j in range(self.joint_count - 1, -1, -1):  # children come after parents
            p = parents[j]
            if mode[j] and p >= 0 and not mode[p]:
                mode[p] = 1
        return mode

    def _mask(self, joints):
        count = self.joint_count
        if joints is None:
            return np.ones(count, dtype=bool)
        joints = np.asarray(joints)
        if joints.dtype == bool:
            if joints.shape != (count,):
                raise InputError(f"joints: expected a boolean mask of shape ({count},), got {joints.shape}")
            return joints
        mask = np.zeros(count, dtype=bool)
        if joints.size and (joints.min() < 0 or joints.max() >= count):
            raise InputError(f"joints: indices must lie in [0, {count}), got {joints.min()}..{joints.max()}")
        mask[joints.astype(np.int64)] = True
        return mask

    def local_transforms(self, clip, times=None, *, rotation="slerp") -> np.ndarray:
        """Local transforms ``(F, J, 4, 4)`` of ``clip`` sampled at ``times`` (seconds; default
        its own key times). Joints are matched by name; joints the clip does not animate keep
        their rest transform."""
        if times is None:
            t, translations, rotations, scales = clip.times, clip.translations, clip.rotations, clip.scales
        else:
            t, translations, rotations, scales, _ = clip.sample_arrays(times, rotation=rotation)
        frames = t.shape[0]
        where = self._clip_joints(clip.joint_names)
        animated = xform.compose_trs(translations, rotations, scales)
        if np.array_equal(where, np.arange(self.joint_count)):
            return animated  # the clip drives every joint, in stored order: nothing stays at rest
        local = np.broadcast_to(self.rest_transforms, (frames, self.joint_count, 4, 4)).copy()
        if where.size:
            local[:, where] = animated
        return local

    def evaluate(self, clip, times=None, *, joints=None, rotation="slerp", to_world=None, fill=None) -> np.ndarray:
        """Skinning transforms ``(F, J, 4, 4)`` of ``clip`` at ``times`` for every frame at once.

        ``joints`` limits the work to the joints that influence vertices (and their ancestors);
        the others get ``fill`` (a (4, 4) matrix; default NaN everywhere, so that using them by
        mistake shows). ``to_world`` ``(4, 4)`` or ``(F, 4, 4)``: the skeleton's space → world,
        multiplied on the left of every skinning transform (which then takes bind-pose points
        to posed world points).
        """
        if rotation not in ROTATION_MODES:
            raise InputError(f"rotation: expected one of {ROTATION_MODES}, got {rotation!r}")
        count = self.joint_count
        fill = np.full((4, 4), np.nan) if fill is None else np.asarray(fill, dtype=np.float64)
        if fill.shape != (4, 4):
            raise InputError(f"fill: expected a (4, 4) matrix, got shape {fill.shape}")
        if to_world is not None:
            to_world = np.asarray(to_world, dtype=np.float64)
            if to_world.shape[-2:] != (4, 4) or to_world.ndim not in (2, 3):
                raise InputError(f"to_world: expected shape (4, 4) or (F, 4, 4), got {to_world.shape}")
        if _native is None:
            return self._evaluate_numpy(clip, times, joints, rotation, to_world, fill)
        where = self._clip_joints(clip.joint_names)
        rows = clip.key_indices(clip.times if times is None else times)
        if rows is None:
            # Times between keys: NumPy interpolates the keys, the kernel takes one row per frame.
            _, translations, rotations, scales, _ = clip.sample_arrays(times, rotation=rotation)
            rows = np.arange(translations.shape[0])
        else:
            translations, rotations, scales = clip.translations, clip.rotations, clip.scales
        frames = rows.shape[0]
        if to_world is not None and to_world.ndim == 3 and to_world.shape[0] != frames:
            raise InputError(f"to_world: expected {frames} matrices (one per time), got {to_world.shape[0]}")
        mode = self._joint_modes(joints)
        out = np.empty((frames, count, 4, 4))
        _native.skinning_transforms(
            *(np.ascontiguousarray(a, dtype=np.float64) for a in (translations, rotations, scales)),
            np.ascontiguousarray(rows, dtype=np.int64), where, self.rest_transforms, np.ascontiguousarray(self.parents),
            mode, np.ascontiguousarray(self._inverse_bind), np.zeros(0) if to_world is None else np.ascontiguousarray(to_world),
            np.ascontiguousarray(fill), out,
            translations.shape[0], where.shape[0],
        )
        return out

    def _clip_joints(self, joint_names):
        """(A,) int64 stored index of each of a clip's ``joint_names`` (InputError for unknown
        names); memoized per names, as a rig evaluates the same clip again and again."""
        memo = self._memo
        key = ("clip", joint_names)
        if key not in memo:
            index_of = self._index_of
            try:
                where = np.array([index_of[n] for n in joint_names], dtype=np.int64)
            except (KeyError, TypeError):  # name the first unknown one, as index() does
                where = np.array([self.index(n) for n in joint_names], dtype=np.int64)
            where.flags.writeable = False
            memo[key] = where
        return memo[key]

    def _joint_modes(self, joints):
        """(J,) uint8 per joint for the compiled path: 0 not evaluated, 1 evaluated as an
        ancestor of ``joints`` only, 2 in ``joints`` (all 2 for None); memoized per ``joints``."""
        a = None if joints is None else np.asarray(joints)
        key = ("modes", None if a is None else (a.dtype.str, a.shape, a.tobytes()))
        memo = self._memo
        if key not in memo:
            # One walk marks ancestors and joints (a closure mask, then a second mask and a
            # uint8 sum, cost more NumPy calls).
            mode = np.array(self._closure_modes(a), dtype=np.uint8)
            mode.flags.writeable = False
            memo[key] = mode
        return memo[key]

    @functools.cached_property
    def _memo(self):
        return _BoundedMemo()

    def _evaluate_numpy(self, clip, times, joints, rotation, to_world, fill):
        """The reference twin of the compiled path (and the fallback without it)."""
        local = self.local_transforms(clip, times, rotation=rotation)
        xf = self.skinning_transforms(self.world_transforms(local, joints=joints), joints=joints)
        if to_world is not None:
            if to_world.ndim == 3 and to_world.shape[0] != xf.shape[0]:
                raise InputError(f"to_world: expected {xf.shape[0]} matrices (one per time), got {to_world.shape[0]}")
            xf = (to_world if to_world.ndim == 2 else to_world[:, None]) @ xf
        if joints is not None:
            xf[:, ~self._mask(joints)] = fill
        return xf
