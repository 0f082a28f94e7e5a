"""USD in and out: UsdSkel rigs and point caches → a ``Scene``; baked point caches → USD.

The only module of animkit that imports ``pxr``. Every USD convention is converted here and
nowhere else:

- USD matrices are row-vector (``p' = p · M``): transposed to animkit's column vectors.
- Quaternions: USD writes ``(w, x, y, z)`` in text, but ``GfQuat``'s memory layout is imaginary
  first, so a ``VtQuatfArray`` buffer already reads as animkit's ``(x, y, z, w)``; this is checked
  once at import time (``_QUAT_BUFFER_IS_XYZW``) rather than assumed.
- Time codes → seconds with the stage's ``timeCodesPerSecond``. ``bake(times=...)`` takes time
  codes (what a USD user types); everything it hands to the library is in seconds.
- ``upAxis = "Z"`` stages are rotated to y up (−90° about x) on import; ``metersPerUnit`` is
  carried in ``Scene.meters_per_unit``, never applied.
- UsdSkel: skinning happens in skeleton space: ``geomBindTransform`` first, then the skinning
  transforms ``skelSpace_i · bind_i⁻¹``; world = skinned · skelLocalToWorld. A mesh's own
  ``skel:joints`` orders its joint indices; an animation's ``joints`` order is matched by name.
  LBS weights are used as authored (not renormalized). Binding properties (``skel:skeleton``,
  the influences, ``skel:joints``, geomBindTransform, skinning method) inherit down namespace
  from the outermost SkelRoot above the mesh, as UsdSkel populates them; the animation source
  is found on the skeleton or an ancestor of it.

What is kept of a mesh: points (and time samples of them: point caches), polygons fan-
triangulated with a triangle → polygon map, normals (``primvars:normals`` over ``normals``;
vertex/varying → one per point, faceVarying → one per face corner, uniform/constant expanded to
corners/points), UVs from ``primvars:st`` (same rules), influences, geomBindTransform, blend
shapes with in-betweens and the skinning method (``primvars:skel:skinningMethod``, inherited).
Only ``Mesh`` prims are read (UsdSkel also deforms curves and rigid gprims; animkit has no use
for them). A mesh outside every SkelRoot is not skinned, as in UsdSkel. ``bake``, which returns
points only, reads less: no faces (unless "cor" needs them), normals, UVs, nor a skinned mesh's
own transform.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt, Work

from animkit.anim.blendshapes import BlendShape, Inbetween
from animkit.anim.clip import Clip
from animkit.anim.influences import Influences
from animkit.anim.skeleton import Skeleton
from animkit.atomic import atomic_path
from animkit.errors import FormatError, InputError
from animkit.scene import CORNER, VERTEX, Mesh, Rig, Scene, Skin, TransformTrack, evaluate_meshes

_QUAT_BUFFER_IS_XYZW = bool(np.asarray(Vt.QuatfArray([Gf.Quatf(1.0, 0.0, 0.0, 0.0)]))[0, 3] == 1.0)

#: z-up → y-up: (x, y, z) → (x, z, −y), a −90° rotation about x (column vectors).
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])

_METHODS = {"classicLinear": "lbs", "dualQuaternion": "dqs"}

#: Unanimated data is read here: the default value if authored, else the first time sample.
_FIRST = Usd.TimeCode.EarliestTime()

#: Value types that are no value of their own (a spec holding one is left to USD's resolution).
_BLOCKS = (Sdf.ValueBlock,) + ((Sdf.AnimationBlock,) if hasattr(Sdf, "AnimationBlock") else ())


# ---------------------------------------------------------------------------------------------
# Opening


def _open(path):
    """The stage of ``path``, composed cold. The path is checked (missing, a folder) only when
    USD cannot open it: the file system calls would otherwise be paid on every load."""
    try:
        stage = Usd.Stage.Open(os.fspath(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        _check_path(path)
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise FormatError(f"{path}: not a readable USD stage ({first.strip()})") from None
    if stage is None:
        _check_path(path)
        raise FormatError(f"{path}: not a readable USD stage")
    return stage


def _check_path(path):
    path = Path(path)
    if not path.exists():
        raise InputError(f"path: USD file {str(path)!r} does not exist")
    if path.is_dir():
        raise InputError(f"path: {str(path)!r} is a folder, expected a .usd/.usda/.usdc/.usdz file")


# ---------------------------------------------------------------------------------------------
# Small readers


def _prim_name(prim):
    return f"<{prim.GetPath()}>"


def _array(value, dtype, width=None):
    """A Vt array (or None) → NumPy via its buffer, no per-element Python work."""
    if value is None:
        return None
    a = np.asarray(value)
    if width is not None:
        a = a.reshape(-1, width)
    return a.astype(dtype, copy=False)


def _column_matrices(value):
    """Row-vector Vt matrices → column-vector ``(N, 4, 4)`` float64."""
    return np.asarray(value, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)


def _row_matrices(m):
    """Column-vector ``(N, 4, 4)`` → USD's row-vector Vt matrices (``_column_matrices`` undone)."""
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(m, -1, -2), dtype=np.float64))


class _Name:
    """A prim's name for error messages, formatted only when a message is (most loads raise
    nothing, and formatting a path costs more than the read it describes)."""

    __slots__ = ("prim",)

    def __init__(self, prim):
        self.prim = prim

    def __format__(self, spec):
        return _prim_name(self.prim)


#: UsdSkel binding properties a mesh inherits from its ancestors.
_INHERITED = ("primvars:skel:jointIndices", "primvars:skel:jointWeights", "skel:joints",
              "primvars:skel:geomBindTransform", "primvars:skel:skinningMethod")


def _binding_walk(prim):
    """``(attrs, owner, rel, in_skel_root, has_shapes)`` of a mesh, as UsdSkel binds it: binding
    properties inherit down namespace from the outermost SkelRoot above the mesh (UsdSkel
    populates each outermost SkelRoot's subtree; opinions above it bind nothing). ``attrs``:
    name → the nearest authored attribute of each ``_INHERITED`` name on ``prim`` or an
    ancestor in that scope; ``owner``, ``rel``: the nearest prim there with authored
    ``skel:skeleton`` targets and that relationship (or None, None); ``in_skel_root``: there is
    such a SkelRoot; ``has_shapes``: the mesh itself authors ``skel:blendShapes``. One walk up
    for the scope, then one authored-names query per prim of it (a GetAttribute or
    GetRelationship per name and prim costs more)."""
    chain, outermost = [], -1
    p = prim
    while p and not p.IsPseudoRoot():
        if p.IsA(UsdSkel.Root):
            outermost = len(chain)
        chain.append(p)
        p = p.GetParent()
    if outermost < 0:
        return {}, None, None, False, False
    attrs, wanted = {}, set(_INHERITED)
    owner = rel = None
    names = prim.GetAuthoredPropertyNames()
    has_shapes = "skel:blendShapes" in names and prim.GetAttribute("skel:blendShapes").HasAuthoredValue()
    for level, p in enumerate(chain[:outermost + 1]):
        if level:
            names = p.GetAuthoredPropertyNames()
        for n in wanted.intersection(names):
            attr = p.GetAttribute(n)
            if attr and attr.HasAuthoredValue():
                attrs[n] = attr
        wanted.difference_update(attrs)
        if rel is None and "skel:skeleton" in names:
            candidate = p.GetRelationship("skel:skeleton")
            if candidate.HasAuthoredTargets():
                owner, rel = p, candidate
        if not wanted and rel is not None:
            break
    return attrs, owner, rel, True, has_shapes


def _inherited_rel(prim, name):
    p = prim
    while p and not p.IsPseudoRoot():
        rel = p.GetRelationship(name)
        if rel and rel.HasAuthoredTargets():
            return p, rel
        p = p.GetParent()
    return None, None


def _single_target(owner, rel, name, schema, kind):
    targets = rel.GetForwardedTargets()
    if len(targets) != 1:
        raise FormatError(f"{_prim_name(owner)}: {name} has {len(targets)} targets, expected one {kind}")
    target = owner.GetStage().GetPrimAtPath(targets[0])
    if not target or not target.IsA(schema):
        what = target.GetTypeName() or "untyped" if target else "nothing"
        raise FormatError(
            f"{_prim_name(owner)}: {name} targets <{targets[0]}>, which is {what}, expected a {kind}"
        )
    return target


def _spec_samples(spec):
    """``(codes, values)`` of an attribute spec's time samples (layer time, ascending), read in
    one call; None when it has none or they are not all values of one pxr type (a blocked
    sample, mixed types), which only USD's value resolution then answers."""
    samples = spec.GetInfo("timeSamples")
    codes = list(samples)
    # pxr builds the dictionary in time order: its values are then the keys' in order.
    values = list(samples.values())
    if codes != sorted(codes):
        codes.sort()
        values = [samples[c] for c in codes]
    if not values or len(set(map(type, values))) != 1:
        return None
    kind = type(values[0])
    if not kind.__module__.startswith("pxr") or kind in _BLOCKS:
        return None
    return codes, values


def _one_spec_samples(attr, root_layer=None):
    """``(codes, values)``: ``attr``'s time samples (stage time codes, ascending) and their values,
    read from its one spec's sample dictionary in one call (~7x faster than a Get per code);
    None where that would not be what USD resolves: other opinions, no samples, blocked samples,
    values of mixed types, or keys that are not the stage's time codes. The caller has checked
    that the attribute's value source is its time samples (not value clips or a default).

    The keys are layer time: they are the stage's when the spec lies in the stage's root layer
    (``root_layer``, looked up when not given) at the attribute's own path (no layer offset,
    reference or rate change can apply there); elsewhere they are used only when they equal
    ``GetTimeSamples()``.
    """
    stack = attr.GetPropertyStack(_FIRST)
    if len(stack) != 1:
        return None
    spec = stack[0]
    read = _spec_samples(spec)
    if read is None:
        return None
    codes, values = read
    root_layer = attr.GetStage().GetRootLayer() if root_layer is None else root_layer
    direct = spec.layer == root_layer and spec.path == attr.GetPath()
    if not direct and codes != list(attr.GetTimeSamples()):
        return None
    return codes, values


def _resolved_values(attr, codes):
    """``attr``'s values resolved by USD at each of ``codes`` (interpolated between samples)."""
    query = Usd.AttributeQuery(attr)  # resolves the value source once, not per Get (~2x faster)
    return [query.Get(t) for t in codes]


def _values_at(attr, codes):
    """``attr``'s values at the time codes ``codes`` (a sorted list), one per code: its one
    spec's samples when they are keyed exactly at ``codes`` (see ``_one_spec_samples``),
    otherwise one resolved Get per code."""
    if attr.GetResolveInfo().GetSource() == Usd.ResolveInfoSourceTimeSamples:
        read = _one_spec_samples(attr)
        if read is not None and read[0] == codes:
            return read[1]
    return _resolved_values(attr, codes)


def _channel_samples(attr, root_layer):
    """How an animation channel varies: ``(codes, values)`` — its own time codes (stage time)
    and its values at them, or None for the values when they must be resolved code by code;
    ``([], [value])`` for a constant (default or fallback) value; None when it has no value.
    One value-source query instead of HasValue + HasAuthoredValue + GetTimeSamples (~50 us of
    pxr calls per channel)."""
    source = attr.GetResolveInfo().GetSource()
    if source == Usd.ResolveInfoSourceNone:
        return None
    if source in (Usd.ResolveInfoSourceDefault, Usd.ResolveInfoSourceFallback):
        return [], [attr.Get(Usd.TimeCode.Default())]
    if source == Usd.ResolveInfoSourceTimeSamples:
        read = _one_spec_samples(attr, root_layer)
        if read is not None:
            return read
    return list(attr.GetTimeSamples()), None


class _Xforms:
    """World transforms of one load's prims: a ``UsdGeom.XformCache`` (at the default time)
    shares the ancestors' constant matrices between the prims of one load; ``times`` (prim
    path → frozenset) the sample times of each chain of ancestors."""

    def __init__(self):
        self.cache = UsdGeom.XformCache()
        self.times = {}

    def sample_times(self, prim):
        """Time samples of the transform ops of ``prim`` and its ancestors (a new set): walked
        up to a known ancestor, then down again in one loop."""
        chain = []
        p = prim
        while True:
            path = p.GetPath()
            known = self.times.get(path)
            if known is not None:
                break
            chain.append((path, p))
            p = p.GetParent()
            if not p or p.IsPseudoRoot():
                known = frozenset()
                break
        for path, p in reversed(chain):
            # A transform with at most one sample per op is constant (False for a prim that is
            # not Xformable, which asking costs less than testing its type first): only varying
            # ones are asked for their samples (GetTimeSamples resolves every op).
            xf = UsdGeom.Xformable(p)
            if xf.TransformMightBeTimeVarying():
                known = known.union(xf.GetTimeSamples())
            self.times[path] = known
        return set(known)

    def track(self, prim, tcps, up):
        """``prim``'s local-to-world transform over time (constant when no transform op of it
        or its ancestors is animated), z-up stages turned by ``up``."""
        times = self.sample_times(prim)
        if not times:
            return TransformTrack(np.zeros(1), up @ np.asarray(self.cache.GetLocalToWorldTransform(prim)).T)
        # Keyed at every authored sample and every whole time code between them, so that a bake
        # at time codes is exact (USD interpolates the ops, not the matrices).
        lo, hi = min(times), max(times)
        times.update(np.arange(np.ceil(lo), np.floor(hi) + 1).tolist())
        codes = sorted(times)
        cache = UsdGeom.XformCache()
        mats = []
        for t in codes:
            cache.SetTime(t)
            mats.append(cache.GetLocalToWorldTransform(prim))
        return TransformTrack(np.array(codes) / tcps, up @ np.array(mats).transpose(0, 2, 1))


# ---------------------------------------------------------------------------------------------
# Skeletons and animations


def _token_list(tokens):
    """A VtTokenArray (or None, or another sequence of str) as a list of str. A VtTokenArray's
    text ``[a, b, c]`` is split at ", " when that gives one piece per token, which proves no
    token holds ", " (each one would add a piece); ~5x faster than iterating, which has pxr make
    a Python str per token and end in a C++ exception."""
    if tokens is None:
        return []
    count = len(tokens)
    if count and isinstance(tokens, Vt.TokenArray):
        text = str(tokens)
        pieces = text[1:-1].split(", ")
        if len(pieces) == count:
            return pieces
    return list(tokens)


#: Joint paths UsdSkel.Topology reads as ``_joint_parents`` does, one per line: relative prim
#: paths of plain identifiers (anything else, "..", absolute paths, other characters, goes to
#: UsdSkel).
_PLAIN_JOINTS = re.compile(r"[A-Za-z_]\w*(?:/[A-Za-z_]\w*)*(?:\n[A-Za-z_]\w*(?:/[A-Za-z_]\w*)*)*", re.ASCII)


def _joint_parents(joints):
    """UsdSkel.Topology's parent indices of distinct plain joint paths, each joint's nearest
    ancestor path in the list (not only its direct parent) or -1, when every parent comes before
    its child (what Topology.Validate requires); None otherwise, for UsdSkel.Topology to decide
    and explain. A Python pass over a skeleton's few joints costs less than the Topology."""
    index = {name: i for i, name in enumerate(joints)}
    if len(index) != len(joints) or not _PLAIN_JOINTS.fullmatch("\n".join(joints)):
        return None
    parents = []
    for i, name in enumerate(joints):
        parent = -1
        while "/" in name:
            name = name.rpartition("/")[0]
            parent = index.get(name, -1)
            if parent >= 0:
                break
        if parent >= i:
            return None
        parents.append(parent)
    return parents


def _read_skeleton(skel_prim):
    """``(Skeleton, joints)`` of a Skeleton prim; ``joints`` is its ``joints`` attribute as read
    (a VtTokenArray, or None), which an animation naming the same joints shares."""
    skel = UsdSkel.Skeleton(skel_prim)
    return _skeleton_from(_Name(skel_prim), skel.GetJointsAttr().Get(_FIRST),
                          skel.GetBindTransformsAttr().Get(_FIRST), skel.GetRestTransformsAttr().Get(_FIRST))


def _skeleton_from(name, tokens, bind_value, rest_value):
    """``_read_skeleton``'s result from the values read: ``joints``, ``bindTransforms`` and
    ``restTransforms`` as USD holds them (None when not authored); ``name`` names the prim."""
    joints = _token_list(tokens)
    if not joints:
        # Valid: a skeleton that only carries blend-shape animation.
        empty = np.zeros((0, 4, 4))
        return Skeleton((), np.zeros(0, np.int64), empty, empty), tokens
    parents = _joint_parents(joints)
    if parents is None:
        topology = UsdSkel.Topology(tokens)  # the VtTokenArray as read: no rebuild from the list
        ok, reason = topology.Validate()
        if not ok:
            raise FormatError(f"skeleton {name}: 'joints' is not a valid hierarchy ({reason})")
        parents = topology.GetParentIndices()
    parents = np.asarray(parents, dtype=np.int64)
    if bind_value is None or len(bind_value) != len(joints):
        got = 0 if bind_value is None else len(bind_value)
        raise FormatError(f"skeleton {name}: 'bindTransforms' has {got} matrices, expected {len(joints)} (one per joint)")
    bind = _column_matrices(bind_value)
    if rest_value is None or len(rest_value) == 0:
        # No rest pose authored: the bind pose expressed parent-relative stands in for it.
        parent_bind = np.where(parents[:, None, None] >= 0, bind[np.maximum(parents, 0)], np.eye(4))
        rest = np.linalg.solve(parent_bind, bind)
    elif len(rest_value) != len(joints):
        raise FormatError(f"skeleton {name}: 'restTransforms' has {len(rest_value)} matrices, expected {len(joints)}")
    else:
        rest = _column_matrices(rest_value)
    return Skeleton(joints, parents, bind, rest), tokens


def _stacked(values, count, width):
    """``(K, count, width)`` float64 of K Vt arrays of one type holding ``count`` elements of
    ``width`` components each: their buffers joined as bytes and converted once (~2x faster
    than ``np.array`` of the list, which converts each array on its own); None when they are
    not all that (a missing or ragged key, mixed types), for the caller to name the bad key."""
    # map() walks the keys in C: a generator's per-key Python step cost more than the join.
    if not values or len(set(map(type, values))) != 1 or values[0] is None:
        return None
    try:
        # Each key's length from its buffer (len() of a Vt array is a slow pxr call, ~1 us).
        views = list(map(memoryview, values))
    except TypeError:
        return None
    if set(map(len, views)) != {count}:
        return None
    try:
        flat = np.frombuffer(b"".join(views), np.asarray(views[0]).dtype)
    except (TypeError, ValueError, BufferError):
        return None
    if flat.size != len(values) * count * width:
        return None
    return flat.astype(np.float64).reshape(len(values), count, width)


#: SkelAnimation channels: attribute name → components per element.
_CHANNELS = {"translations": 3, "rotations": 4, "scales": 3, "blendShapeWeights": 1}


def _read_clip(anim_prim, skeleton, tcps, skeleton_joints=None):
    """The ``Clip`` of a SkelAnimation driving ``skeleton`` (None when it drives nothing);
    ``skeleton_joints``: the skeleton's ``joints`` as read, to share its names when the
    animation's are the same (the usual case)."""
    anim = UsdSkel.Animation(anim_prim)
    tokens = anim.GetJointsAttr().Get(_FIRST)
    shapes = anim.GetBlendShapesAttr().Get(_FIRST)
    attrs = {}
    root_layer = anim_prim.GetStage().GetRootLayer()

    def channel(field):
        attrs[field] = anim_prim.GetAttribute(field)
        return _channel_samples(attrs[field], root_layer)

    return _clip_from(_Name(anim_prim), tokens, shapes, channel, lambda field, codes: _resolved_values(attrs[field], codes),
                      skeleton, tcps, skeleton_joints)


def _clip_from(name, tokens, shapes, channel, resolve, skeleton, tcps, skeleton_joints=None):
    """``_read_clip``'s result from what was read: the animation's ``joints`` and
    ``blendShapes`` (as USD holds them, or None), ``channel(field)`` → how a channel varies
    (``_channel_samples``), ``resolve(field, codes)`` → its values resolved at ``codes``."""
    same = tokens is not None and skeleton_joints is not None and len(tokens) and tokens == skeleton_joints
    # The same joints in the same order: the skeleton's names in its input order, no new list.
    joints = [skeleton.names[i] for i in skeleton.input_to_sorted.tolist()] if same else _token_list(tokens)
    shapes = _token_list(shapes)
    needed = (["translations", "rotations"] if joints else []) + (["blendShapeWeights"] if shapes else [])
    if not needed:
        return None  # an animation that drives nothing: the rest pose
    fields = needed + (["scales"] if joints else [])
    channels = {f: channel(f) for f in fields}
    for field in needed:
        if channels[field] is None:
            raise FormatError(f"animation {name}: '{field}' has no samples (neither a default value nor time samples)")
    keyed = [c[0] for c in channels.values() if c is not None and c[0]]
    # Channels keyed at the same codes (the usual case) need no merge; each list is sorted.
    codes = keyed[0] if keyed and all(k == keyed[0] for k in keyed) else sorted(set().union(*keyed))
    samples = codes or [Usd.TimeCode.Default()]
    if same:
        keep = slice(None)
    else:
        known = set(skeleton.names)
        keep = np.array([j in known for j in joints], dtype=bool)  # joints the skeleton lacks are ignored, as UsdSkel does
        if keep.all():
            keep = slice(None)  # every joint kept (the usual case): no copy of the keys
    count = len(joints)

    def read(field):
        """(K, N, width) float64 of ``field`` at every key (None when it has no value): the
        values read with the channel's samples when they are keyed at every key, one value
        repeated when it is constant, else one resolved Get per key; one NumPy conversion."""
        if channels[field] is None:
            return None
        own, values = channels[field]
        constant = not own and values is not None
        if values is None or (own != codes and not constant):
            values = resolve(field, samples)
        width, expected = _CHANNELS[field], count if field != "blendShapeWeights" else len(shapes)
        a = _stacked(values, expected, width)
        if a is None:
            # A ragged, short or missing key (or keys of mixed types): name the first bad one.
            sizes = [len(v) if hasattr(v, "__len__") else 0 for v in values]
            if any(n != expected for n in sizes):
                k = next(i for i, n in enumerate(sizes) if n != expected)
                at = "default" if constant or not codes else f"time {samples[k]}"
                raise FormatError(
                    f"animation {name}: '{field}' at {at} has {sizes[k]} values, expected {expected}"
                    f" (one per {'joint' if field != 'blendShapeWeights' else 'blend shape'})"
                )
            a = np.array(values, dtype=np.float64).reshape(len(values), expected, width)
        # A constant channel holds at every key of the others.
        return np.repeat(a, len(samples), axis=0) if constant and len(samples) > 1 else a

    if joints:
        translations = read("translations")[:, keep]
        rotations = read("rotations")[:, keep]
        if not _QUAT_BUFFER_IS_XYZW:
            rotations = rotations[..., [1, 2, 3, 0]]
        scales = read("scales")
        scales = None if scales is None else scales[:, keep]
    else:
        translations, rotations = np.zeros((len(samples), 0, 3)), np.zeros((len(samples), 0, 4))
        scales = None
    weights = read("blendShapeWeights")[..., 0] if shapes else None
    seconds = np.array(codes, dtype=np.float64) / tcps if codes else np.zeros(1)
    try:
        kept = joints if isinstance(keep, slice) else [j for j, k in zip(joints, keep) if k]
        return Clip(seconds, tuple(kept), translations, rotations, scales,
                    tuple(shapes), weights)
    except InputError as exc:
        raise FormatError(f"animation {name}: {exc}") from None


# ---------------------------------------------------------------------------------------------
# Meshes


def triangulate(counts, indices):
    """Fan-triangulate polygons: ``counts (P,)`` corners per face, ``indices (C,)`` their points.

    Returns ``faces (T, 3)`` int32 point indices, ``triangle_face (T,)`` int32 and ``corners
    (T, 3)`` int32 face-corner indices; face k of n corners gives triangles (c0, c_i, c_{i+1}),
    i = 1..n−2. Faces of fewer than 3 corners give none. Vectorized over all faces.
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if counts.size and indices.size == 3 * counts.size and (counts == 3).all():
        # Already triangles (most real assets): each face is its own triangle, corners in order.
        order = np.arange(indices.size, dtype=np.int32).reshape(-1, 3)
        return indices.reshape(-1, 3).astype(np.int32), np.arange(counts.size, dtype=np.int32), order
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]) if counts.size else np.zeros(0, np.int64)
    per_face = np.maximum(counts - 2, 0)
    triangle_face = np.repeat(np.arange(counts.size), per_face)
    # i-th triangle of its face: position minus the face's first triangle.
    first = np.concatenate([[0], np.cumsum(per_face)[:-1]]) if counts.size else np.zeros(0, np.int64)
    i = np.arange(triangle_face.size) - first[triangle_face]
    base = starts[triangle_face]
    corners = np.stack([base, base + i + 1, base + i + 2], axis=1)
    return (indices[corners].astype(np.int32), triangle_face.astype(np.int32), corners.astype(np.int32))


def _interpolated(prim, label, values, interpolation, points, counts, corner_points, width):
    """Per-point (VERTEX) or per-corner (CORNER) values of a primvar of any interpolation."""
    faces_n, corners_n = counts.shape[0], corner_points.shape[0]
    values = np.asarray(values, dtype=np.float32).reshape(-1, width)
    if interpolation in ("vertex", "varying"):
        if values.shape[0] != points:
            raise FormatError(f"mesh {_prim_name(prim)}: '{label}' has {values.shape[0]} {interpolation} values, expected {points}")
        return values, VERTEX
    if interpolation == "faceVarying":
        if values.shape[0] != corners_n:
            raise FormatError(f"mesh {_prim_name(prim)}: '{label}' has {values.shape[0]} faceVarying values, expected {corners_n}")
        return values, CORNER
    if interpolation == "uniform":
        if values.shape[0] != faces_n:
            raise FormatError(f"mesh {_prim_name(prim)}: '{label}' has {values.shape[0]} uniform values, expected {faces_n}")
        return np.repeat(values, counts, axis=0), CORNER
    if values.shape[0] < 1:
        raise FormatError(f"mesh {_prim_name(prim)}: constant '{label}' has no value")
    return np.broadcast_to(values[:1], (points, width)).copy(), VERTEX


def _primvar_values(prim, names, attr_fallback=None):
    """(values Vt, interpolation, attribute) of the first authored primvar in ``names``
    (indexed primvars flattened), else of ``attr_fallback`` (an attribute and its
    interpolation), else None."""
    api = UsdGeom.PrimvarsAPI(prim)
    for n in names:
        pv = api.GetPrimvar(n)
        if pv and pv.HasAuthoredValue():
            return pv, pv.GetInterpolation()
    if attr_fallback is not None and attr_fallback[0].HasAuthoredValue():
        return attr_fallback
    return None, None


def _read_mesh(prim, tcps, up, rig_of, xforms, *, geometry=True):
    """A ``Mesh`` of ``prim``. ``geometry=False`` (``bake``, which returns points only) reads
    what the points need and nothing else: no faces, normals or UVs (the mesh gets empty
    connectivity and none of them), which is most of a mesh's read time, and for a skinned mesh
    no world transform (it gets the identity)."""
    mesh = UsdGeom.Mesh(prim)
    name = _Name(prim)
    topology = _read_topology(mesh, name) if geometry else None
    points_attr = mesh.GetPointsAttr()
    codes = list(points_attr.GetTimeSamples())
    point_samples = point_times = None
    if len(codes) > 1:
        frames = _values_at(points_attr, codes)  # one pxr read per sample (or all at once), one conversion
        sizes = {0 if f is None else len(f) for f in frames}
        if len(sizes) != 1:
            raise FormatError(f"mesh {name}: 'points' changes its count over time ({sorted(sizes)}); animkit needs fixed connectivity")
        point_samples = np.array(frames, dtype=np.float32).reshape(len(codes), -1, 3)
        point_times = np.asarray(codes, dtype=np.float64) / tcps
        points = point_samples[0]
    else:
        value = points_attr.Get(_FIRST)
        if value is None:
            raise FormatError(f"mesh {name}: 'points' is not authored")
        points = _array(value, np.float32, 3)
    count = points.shape[0]
    surface = _NO_SURFACE if topology is None else _read_surface(
        prim, mesh, name, count, topology, codes if point_samples is not None else None)
    rig, skin, has_shapes = rig_of(prim, count)
    blend_shapes = _read_blend_shapes(prim, count) if has_shapes else ()
    # Skinned points never use the mesh's own transform: a points-only read leaves it unread.
    placed = skin is None or topology is not None
    return Mesh(
        path=str(prim.GetPath()), points=points,
        local_to_world=xforms.track(prim, tcps, up) if placed else _UNPLACED,
        point_times=point_times, point_samples=point_samples, rig=rig, skin=skin, blend_shapes=blend_shapes,
        **surface,
    )


def _read_only(a):
    a.flags.writeable = False
    return a


#: The world transform given to a skinned mesh read without its geometry (unused by skinning).
_UNPLACED = TransformTrack.constant()

#: The surface fields of a mesh read without its geometry (``_read_mesh(geometry=False)``).
_NO_SURFACE = {"faces": _read_only(np.zeros((0, 3), np.int32)), "triangle_face": _read_only(np.zeros(0, np.int32)),
               "corners": _read_only(np.zeros((0, 3), np.int32)), "corner_points": _read_only(np.zeros(0, np.int32))}


def _read_topology(mesh, name):
    """``(counts, corner_points)`` int64 of a mesh, checked as far as they can be without the points."""
    counts = _array(mesh.GetFaceVertexCountsAttr().Get(_FIRST), np.int64)
    corner_points = _array(mesh.GetFaceVertexIndicesAttr().Get(_FIRST), np.int64)
    if counts is None or corner_points is None:
        raise FormatError(f"mesh {name}: faceVertexCounts/faceVertexIndices are not authored")
    if counts.size and counts.min() < 0:
        raise FormatError(f"mesh {name}: 'faceVertexCounts' has a negative count")
    if counts.sum() != corner_points.size:
        raise FormatError(
            f"mesh {name}: 'faceVertexCounts' sums to {int(counts.sum())} but 'faceVertexIndices' has {corner_points.size}"
        )
    return counts, corner_points


def _read_surface(prim, mesh, name, count, topology, codes):
    """``Mesh`` keyword arguments of ``prim``'s surface of ``count`` points: triangulated
    connectivity, normals (time-sampled too when the points are: ``codes``, else None) and UVs."""
    counts, corner_points = topology
    if corner_points.size and (corner_points.min() < 0 or corner_points.max() >= count):
        bad = int(np.flatnonzero((corner_points < 0) | (corner_points >= count))[0])
        raise FormatError(f"mesh {name}: 'faceVertexIndices' entry {bad} is {int(corner_points[bad])}, expected [0, {count})")
    faces, triangle_face, corners = triangulate(counts, corner_points)
    if mesh.GetOrientationAttr().Get(_FIRST) == UsdGeom.Tokens.leftHanded:
        faces, corners = faces[:, [0, 2, 1]], corners[:, [0, 2, 1]]  # keep counter-clockwise fronts

    normals = normals_interp = normal_samples = None
    source, interp = _primvar_values(prim, ["normals"], (mesh.GetNormalsAttr(), mesh.GetNormalsInterpolation()))
    if source is not None:
        flat = source.ComputeFlattened(_FIRST) if isinstance(source, UsdGeom.Primvar) else source.Get(_FIRST)
        if flat is not None and len(flat):
            normals, normals_interp = _interpolated(prim, "normals", flat, interp, count, counts, corner_points, 3)
            attr = source.GetAttr() if isinstance(source, UsdGeom.Primvar) else source
            if codes is not None and attr.GetNumTimeSamples() > 1:
                normal_samples = np.stack([
                    _interpolated(prim, "normals", (source.ComputeFlattened(t) if isinstance(source, UsdGeom.Primvar) else source.Get(t)),
                                  interp, count, counts, corner_points, 3)[0]
                    for t in codes
                ])
    uvs = uvs_interp = None
    pv, interp = _primvar_values(prim, ["st", "st0", "UVMap"])
    if pv is not None:
        flat = pv.ComputeFlattened(_FIRST)
        if flat is not None and len(flat):
            uvs, uvs_interp = _interpolated(prim, "primvars:st", flat, interp, count, counts, corner_points, 2)
    return {"faces": faces, "triangle_face": triangle_face, "corners": corners,
            "corner_points": corner_points.astype(np.int32), "normals": normals,
            "normals_interpolation": normals_interp or VERTEX, "uvs": uvs,
            "uvs_interpolation": uvs_interp or VERTEX, "normal_samples": normal_samples}


def _read_blend_shapes(prim, count):
    binding = UsdSkel.BindingAPI(prim)
    names_attr = binding.GetBlendShapesAttr()
    if not names_attr.HasAuthoredValue():
        return ()
    names = _token_list(names_attr.Get(_FIRST))
    targets = binding.GetBlendShapeTargetsRel().GetForwardedTargets()
    if len(targets) != len(names):
        raise FormatError(
            f"mesh {_prim_name(prim)}: 'skel:blendShapes' names {len(names)} shapes but 'skel:blendShapeTargets' has {len(targets)} targets"
        )
    stage = prim.GetStage()
    shapes = []
    for channel, target in zip(names, targets):
        shape_prim = stage.GetPrimAtPath(target)
        if not shape_prim or not shape_prim.IsA(UsdSkel.BlendShape):
            raise FormatError(f"mesh {_prim_name(prim)}: 'skel:blendShapeTargets' names <{target}>, which is not a BlendShape")
        shape = UsdSkel.BlendShape(shape_prim)
        indices = _array(shape.GetPointIndicesAttr().Get(_FIRST), np.int64)
        offsets = _array(shape.GetOffsetsAttr().Get(_FIRST), np.float32, 3)
        normal_offsets = _array(shape.GetNormalOffsetsAttr().Get(_FIRST), np.float32, 3)
        size = indices.size if indices is not None else count
        if indices is not None and indices.size and (indices.min() < 0 or indices.max() >= count):
            bad = int(np.flatnonzero((indices < 0) | (indices >= count))[0])
            raise FormatError(f"blend shape {_prim_name(shape_prim)}: 'pointIndices' entry {bad} is {int(indices[bad])}, the mesh has {count} points")
        # A shape may carry only normal offsets (or only offsets): the other is zero.
        offsets = np.zeros((size, 3), np.float32) if offsets is None or offsets.size == 0 else offsets
        between = []
        for ib in shape.GetInbetweens():
            ib_off = _array(ib.GetOffsets(), np.float32, 3)
            ib_nrm = _array(ib.GetNormalOffsets(), np.float32, 3)
            between.append(Inbetween(float(ib.GetWeight()), np.zeros((size, 3), np.float32) if ib_off is None else ib_off,
                                     ib_nrm if ib_nrm is not None and ib_nrm.size else None))
        try:
            shapes.append(BlendShape(channel, offsets, indices, normal_offsets if normal_offsets is not None and normal_offsets.size else None,
                                     tuple(between)))
        except InputError as exc:
            raise FormatError(f"blend shape {_prim_name(shape_prim)}: {exc}") from None
    return tuple(shapes)


# ---------------------------------------------------------------------------------------------
# Skin bindings


class _Rigs:
    """Skeleton instances (skeleton + animation) met so far, read once each."""

    def __init__(self, tcps, up):
        self.tcps, self.up = tcps, up
        self.index = {}
        self.rigs = []
        self.xforms = _Xforms()
        self.animations = {}  # skeleton path → its bound SkelAnimation prim (or None)

    def get(self, skel_prim, anim_prim):
        key = (skel_prim.GetPath(), anim_prim.GetPath() if anim_prim else None)
        if key not in self.index:
            skeleton, joints = _read_skeleton(skel_prim)
            clip = _read_clip(anim_prim, skeleton, self.tcps, joints) if anim_prim else None
            self.index[key] = len(self.rigs)
            self.rigs.append(Rig(str(skel_prim.GetPath()), skeleton, clip, self.xforms.track(skel_prim, self.tcps, self.up)))
        return self.index[key]

    def _animation(self, skel_prim):
        """The SkelAnimation bound to ``skel_prim`` (or None), resolved once per skeleton."""
        path = skel_prim.GetPath()
        if path not in self.animations:
            # The animation source binds on the skeleton or (older assets) an ancestor of it.
            owner, rel = _inherited_rel(skel_prim, "skel:animationSource")
            self.animations[path] = None if rel is None else _single_target(
                owner, rel, "skel:animationSource", UsdSkel.Animation, "SkelAnimation")
        return self.animations[path]

    def binding(self, prim, count):
        """``(rig index or None, Skin or None, has_shapes)`` of a mesh; ``has_shapes``: it is
        bound to a rig and authors ``skel:blendShapes`` (whose targets are still to be read)."""
        name = _Name(prim)
        inherited, owner, rel, in_skel_root, has_shapes = _binding_walk(prim)
        indices_attr = inherited.get("primvars:skel:jointIndices")
        weights_attr = inherited.get("primvars:skel:jointWeights")
        if not (indices_attr or weights_attr or has_shapes) or not in_skel_root:
            return None, None, False
        if rel is None:
            field = "primvars:skel:jointIndices" if indices_attr or weights_attr else "skel:blendShapes"
            raise FormatError(f"mesh {name}: has '{field}' but no 'skel:skeleton' binding on it or an ancestor"
                              " within its SkelRoot (UsdSkel ignores bindings above the outermost SkelRoot)")
        skel_prim = _single_target(owner, rel, "skel:skeleton", UsdSkel.Skeleton, "Skeleton")
        rig = self.get(skel_prim, self._animation(skel_prim))
        if not (indices_attr or weights_attr):
            return rig, None, has_shapes
        skeleton = self.rigs[rig].skeleton
        return rig, _read_skin(prim, count, inherited, skeleton), has_shapes


def _read_skin(prim, count, inherited, skeleton):
    name = _Name(prim)
    indices_attr = inherited.get("primvars:skel:jointIndices")
    weights_attr = inherited.get("primvars:skel:jointWeights")
    for field, attr in (("primvars:skel:jointIndices", indices_attr), ("primvars:skel:jointWeights", weights_attr)):
        if attr is None:
            raise FormatError(f"mesh {name}: '{field}' is missing (both jointIndices and jointWeights are needed)")
    idx_pv, w_pv = UsdGeom.Primvar(indices_attr), UsdGeom.Primvar(weights_attr)
    joints_attr = inherited.get("skel:joints")
    geom_attr = inherited.get("primvars:skel:geomBindTransform")
    method_attr = inherited.get("primvars:skel:skinningMethod")
    return _skin_from(
        name, count, skeleton, (idx_pv.GetElementSize(), w_pv.GetElementSize()),
        idx_pv.ComputeFlattened(_FIRST), w_pv.ComputeFlattened(_FIRST), idx_pv.GetInterpolation(),
        None if joints_attr is None else joints_attr.Get(_FIRST),
        None if geom_attr is None else geom_attr.Get(_FIRST),
        None if method_attr is None else method_attr.Get(_FIRST))


def _skin_from(name, count, skeleton, element_sizes, indices, weights, interp, own_joints, geom_value, method_token):
    """``_read_skin``'s result from the values read for a mesh of ``count`` points: the
    elementSizes of jointIndices and jointWeights, their flattened values, the interpolation
    of jointIndices, and the inherited ``skel:joints``, geomBindTransform and skinning method
    (None when not authored); ``name`` names the prim."""
    k, w_k = element_sizes
    if w_k != k:
        raise FormatError(f"mesh {name}: elementSize of jointIndices ({k}) and jointWeights ({w_k}) differ")
    idx = _array(indices, np.int32)  # Vt int[] is int32: no copy
    w = _array(weights, np.float32)
    if idx is None or w is None:
        raise FormatError(f"mesh {name}: jointIndices/jointWeights have no value")
    for field, a in (("primvars:skel:jointIndices", idx), ("primvars:skel:jointWeights", w)):
        if a.size % k:
            raise FormatError(f"mesh {name}: '{field}' has {a.size} values, not a multiple of its elementSize {k}")
    if idx.size != w.size:
        raise FormatError(f"mesh {name}: jointIndices has {idx.size} values but jointWeights has {w.size}")
    if interp == UsdGeom.Tokens.constant:
        if idx.size != k:
            raise FormatError(f"mesh {name}: constant jointIndices has {idx.size} values, expected elementSize {k}")
        # Every point shares the one set of influences (a rigid binding).
        idx = np.broadcast_to(idx, (count, k))
        w = np.broadcast_to(w, (count, k))
    elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        if idx.size != count * k:
            raise FormatError(f"mesh {name}: jointIndices has {idx.size} values, expected {count} points × elementSize {k}")
        idx, w = idx.reshape(count, k), w.reshape(count, k)
    else:
        raise FormatError(f"mesh {name}: jointIndices interpolation {interp!r}, expected 'vertex' or 'constant'")

    if own_joints is not None:
        own = _token_list(own_joints)
        missing = [j for j in own if j not in skeleton.names]
        if missing:
            raise FormatError(f"mesh {name}: 'skel:joints' names {missing[0]!r}, which is not a joint of the bound skeleton")
        mapping = np.array([skeleton.index(j) for j in own], dtype=np.int32)
        field = "primvars:skel:jointIndices (indexing skel:joints)"
    else:
        mapping = skeleton.input_to_sorted.astype(np.int32)
        field = "primvars:skel:jointIndices"
    # Two reductions decide; the point is looked for only when one fails (a mask of every
    # slot costs more than both).
    if idx.size and (idx.min() < 0 or idx.max() >= mapping.shape[0]):
        v = int(np.argwhere((idx < 0) | (idx >= mapping.shape[0]))[0, 0])
        raise FormatError(f"mesh {name}: '{field}' of point {v} is {idx[v].tolist()}, expected joint indices in [0, {mapping.shape[0]})")
    geom = np.eye(4) if geom_value is None else np.asarray(geom_value, dtype=np.float64).T
    method_token = "classicLinear" if method_token is None else str(method_token)
    if method_token not in _METHODS:
        raise FormatError(f"mesh {name}: 'primvars:skel:skinningMethod' is {method_token!r}, expected classicLinear or dualQuaternion")
    # Joints stored in file order (the usual case) need no remapping of the indices (a list
    # comparison of a skeleton's few joints costs less than NumPy's).
    identity = mapping.tolist() == list(range(mapping.shape[0]))
    try:
        # Influences proves the weights finite (its one test of them, not a second one here).
        influences = Influences(idx if identity else mapping[idx], w)
    except InputError as exc:
        bad = np.argwhere(~np.isfinite(w))
        if not bad.size:
            raise FormatError(f"mesh {name}: {exc}") from None
        raise FormatError(f"mesh {name}: 'primvars:skel:jointWeights' of point {int(bad[0, 0])} is not finite") from None
    return Skin(influences, geom, _METHODS[method_token])


# ---------------------------------------------------------------------------------------------
# Flat files: the points of a file that composes to itself, read without a stage


class _NotFlat(Exception):
    """The file is not one ``_Flat`` reads as its stage would (the stage is composed instead)."""


#: Layer metadata that changes nothing a stage composes from the layer's prims (sublayers are
#: checked apart; anything else, e.g. relocates or expression variables, sends the file to USD).
_FLAT_LAYER_FIELDS = frozenset({"customLayerData", "comment", "documentation", "defaultPrim", "startTimeCode",
                                "endTimeCode", "timeCodesPerSecond", "framesPerSecond", "metersPerUnit", "upAxis"})

#: Prim metadata likewise: no composition arc (references, payloads, inherits, specializes,
#: variants), value clips, instancing, activation or child reordering can be among them.
_FLAT_PRIM_FIELDS = frozenset({"specifier", "typeName", "apiSchemas", "kind", "assetInfo", "customData",
                               "comment", "documentation", "hidden", "displayName"})

_SCHEMAS = (UsdGeom.Mesh, UsdSkel.Root, UsdSkel.Skeleton, UsdSkel.Animation, UsdGeom.Xformable)
_KINDS = {}


def _kinds(type_name):
    """``(Mesh, SkelRoot, Skeleton, SkelAnimation, Xformable)``: what ``prim.IsA`` answers for a
    prim of ``type_name``, from the schema registry (once per name)."""
    kinds = _KINDS.get(type_name)
    if kinds is None:
        t = Usd.SchemaRegistry.GetTypeFromName(type_name) if type_name else Tf.Type.Unknown
        kinds = _KINDS[type_name] = tuple(t.IsA(Tf.Type.Find(schema)) for schema in _SCHEMAS)
    return kinds


class _Flat:
    """A layer whose stage is provably the layer itself: no sublayers and, on every prim, no
    composition arc, value clip, instancing, deactivation, reordering or non-``def`` specifier
    (``_FLAT_*_FIELDS``). Each prim of the stage is then one spec of the layer at its own path,
    and an attribute's value its spec's default or time samples, keyed in stage time (the root
    layer's own). Reading the specs skips composing, traversing and tearing down a stage
    (CesiumMan's points-only read: median ~2.6 → ~2.0 ms). ``nodes``: prim path → ``(spec,
    parent path, _kinds)``; ``meshes``: Mesh prim paths in the stage's traversal order (depth
    first, children in authored order).

    Only the common case is read here; whatever else a file holds (blend shapes, point caches,
    indexed or animated binding primvars, transform ops other than one constant matrix,
    relationship forwarding, anything USD would resolve differently or report as an error)
    raises ``_NotFlat`` and the stage is composed instead, so errors are always USD's path's."""

    def __init__(self, layer):
        if layer.subLayerPaths or not _FLAT_LAYER_FIELDS.issuperset(layer.pseudoRoot.ListInfoKeys()):
            raise _NotFlat
        self.layer = layer
        self.nodes, self.meshes = {}, []
        # Children by their names' field and one lookup each: iterating pxr's children views
        # ends in a C++ exception per view (~13 us each, more than the rest of a prim's checks).
        root = Sdf.Path.absoluteRootPath
        stack = [("/" + n, root.AppendChild(n), None) for n in reversed(layer.pseudoRoot.GetInfo("primChildren"))]
        while stack:
            path, sdf_path, parent = stack.pop()
            spec = layer.GetPrimAtPath(sdf_path)
            if not _FLAT_PRIM_FIELDS.issuperset(spec.ListInfoKeys()) or spec.specifier != Sdf.SpecifierDef:
                raise _NotFlat
            kinds = _kinds(spec.typeName)
            self.nodes[path] = (spec, parent, kinds)
            if kinds[0]:
                self.meshes.append(path)
            names = spec.GetInfo("primChildren")
            if names:
                stack.extend((path + "/" + n, sdf_path.AppendChild(n), path) for n in reversed(names))

    def spec(self, path, name):
        """The attribute spec ``name`` of prim ``path``, or None. (No spline can be among an
        attribute's value sources here: USD keys splines on scalar floating-point attributes
        only, and every attribute read here is an array, a matrix or a token.)"""
        return self.layer.GetAttributeAtPath(path + "." + name)

    def value(self, path, name, spec=None):
        """The value of an unanimated attribute (None when it has none); time-sampled or
        blocked ones are refused."""
        spec = self.spec(path, name) if spec is None else spec
        if spec is None:
            return None
        if spec.GetNumTimeSamples():
            raise _NotFlat
        value = spec.default
        if isinstance(value, _BLOCKS):
            raise _NotFlat
        return value

    def channel(self, path, name):
        """``_channel_samples`` of an animation channel: its samples read in one call, its
        default, or None when unauthored (no SkelAnimation channel has a fallback)."""
        spec = self.spec(path, name)
        if spec is None:
            return None
        if spec.GetNumTimeSamples():
            read = _spec_samples(spec)
            if read is None:
                raise _NotFlat
            return read
        value = self.value(path, name, spec)
        return None if value is None else ([], [value])

    def target(self, path, name, kind):
        """``(authored, target)`` of relationship ``name`` of ``path``: whether it has authored
        targets (as ``HasAuthoredTargets``) and then its one target prim of ``_kinds`` index
        ``kind``; anything else (no or several targets, a property, a missing or other prim)
        is refused, as USD's path reports it."""
        rel = self.layer.GetRelationshipAtPath(path + "." + name)
        if rel is None or not rel.HasInfo("targetPaths"):
            return False, None
        targets = rel.targetPathList.GetAppliedItems()
        if len(targets) != 1 or not targets[0].IsAbsolutePath() or not targets[0].IsPrimPath():
            raise _NotFlat
        target = str(targets[0])
        node = self.nodes.get(target)
        if node is None or not node[2][kind]:
            raise _NotFlat
        return True, target

    def world(self, path):
        """``XformCache.GetLocalToWorldTransform`` of prim ``path`` at the default time (row
        vectors, Gf): the product of each Xformable ancestor's one constant ``xformOp:transform``
        (an ancestor without ``xformOpOrder`` adds nothing, nor does one that is not Xformable:
        USD gives it no transform); other ops are refused."""
        chain = []
        while path is not None:
            chain.append(path)
            path = self.nodes[path][1]
        world = None
        for p in reversed(chain):
            if not self.nodes[p][2][4]:
                continue
            order = self.value(p, "xformOpOrder")
            if order is None or not len(order):
                continue
            if len(order) != 1 or order[0] != "xformOp:transform":
                raise _NotFlat
            local = self.value(p, "xformOp:transform")
            if not isinstance(local, Gf.Matrix4d):
                raise _NotFlat
            world = local if world is None else local * world
        return Gf.Matrix4d(1) if world is None else world

    def track(self, path, up):
        return TransformTrack(np.zeros(1), up @ np.asarray(self.world(path)).T)

    def binding(self, path):
        """``_binding_walk`` over the specs: ``(attrs, skeleton path)`` of a mesh, ``attrs``
        name → ``(spec, value)`` of the nearest authored ``_INHERITED`` attribute within
        its outermost SkelRoot; None when it is under no SkelRoot."""
        chain, outermost, p = [], -1, path
        while p is not None:
            spec, parent, kinds = self.nodes[p]
            if kinds[1]:
                outermost = len(chain)
            chain.append((p, spec))
            p = parent
        if outermost < 0:
            return None
        attrs, skeleton = {}, None
        for level, (p, spec) in enumerate(chain[:outermost + 1]):
            names = set(spec.GetInfo("properties"))  # the names' field: no children view to iterate
            if not level and "skel:blendShapes" in names:
                raise _NotFlat  # blend shapes: read by USD's path
            for n in _INHERITED:
                if n not in attrs and n in names:
                    attr = self.spec(p, n)
                    value = None if attr is None else self.value(p, n, attr)
                    if value is not None:
                        if n + ":indices" in names:
                            raise _NotFlat  # an indexed primvar
                        attrs[n] = (attr, value)
            if skeleton is None and "skel:skeleton" in names:
                skeleton = self.target(p, "skel:skeleton", 2)[1]
        return attrs, skeleton

    def animation(self, skeleton):
        """``_Rigs._animation``: the SkelAnimation bound on the skeleton or an ancestor."""
        p = skeleton
        while p is not None:
            authored, target = self.target(p, "skel:animationSource", 3)
            if authored:
                return target
            p = self.nodes[p][1]
        return None


def _flat_scene(layer, path):
    """``_read_scene(path, geometry=False)`` of a flat layer (``_Flat``), without a stage;
    raises ``_NotFlat`` when the layer is not one or holds what only the stage reads."""
    flat = _Flat(layer)
    root = layer.pseudoRoot
    tcps = float(layer.timeCodesPerSecond if layer.HasTimeCodesPerSecond()
                 else layer.framesPerSecond if layer.HasFramesPerSecond() else 24.0) or 24.0
    up_axis = str(root.GetInfo("upAxis")) if root.HasInfo("upAxis") else str(UsdGeom.GetFallbackUpAxis())
    up = Z_UP_TO_Y_UP if up_axis == UsdGeom.Tokens.z else np.eye(4)
    rigs, index, meshes = [], {}, []
    for mesh_path in flat.meshes:
        points = _array(flat.value(mesh_path, "points"), np.float32, 3)
        if points is None:
            raise _NotFlat
        count = points.shape[0]
        binding = flat.binding(mesh_path)
        rig = skin = None
        if binding is not None:
            attrs, skel_path = binding
            values = {n: value for n, (_, value) in attrs.items()}
            if "primvars:skel:jointIndices" in values or "primvars:skel:jointWeights" in values:
                if skel_path is None or "primvars:skel:jointIndices" not in values \
                        or "primvars:skel:jointWeights" not in values:
                    raise _NotFlat
                anim_path = flat.animation(skel_path)
                key = (skel_path, anim_path)
                if key not in index:
                    skeleton, joints = _skeleton_from(
                        skel_path, flat.value(skel_path, "joints"), flat.value(skel_path, "bindTransforms"),
                        flat.value(skel_path, "restTransforms"))
                    clip = None if anim_path is None else _clip_from(
                        anim_path, flat.value(anim_path, "joints"), flat.value(anim_path, "blendShapes"),
                        lambda field, p=anim_path: flat.channel(p, field), _refuse, skeleton, tcps, joints)
                    index[key] = len(rigs)
                    rigs.append(Rig(skel_path, skeleton, clip, flat.track(skel_path, up)))
                rig = index[key]
                indices_spec, weights_spec = attrs["primvars:skel:jointIndices"][0], attrs["primvars:skel:jointWeights"][0]
                skin = _skin_from(
                    mesh_path, count, rigs[rig].skeleton,
                    (indices_spec.GetInfo("elementSize"), weights_spec.GetInfo("elementSize")),
                    values["primvars:skel:jointIndices"], values["primvars:skel:jointWeights"],
                    indices_spec.GetInfo("interpolation"), values.get("skel:joints"),
                    values.get("primvars:skel:geomBindTransform"), values.get("primvars:skel:skinningMethod"))
        meshes.append(Mesh(
            path=mesh_path, points=points, local_to_world=flat.track(mesh_path, up) if skin is None else _UNPLACED,
            rig=rig, skin=skin, blend_shapes=(), **_NO_SURFACE,
        ))
    start = end = None
    if layer.HasStartTimeCode() and layer.HasEndTimeCode():
        start, end = layer.startTimeCode / tcps, layer.endTimeCode / tcps
    meters = float(root.GetInfo("metersPerUnit")) if root.HasInfo("metersPerUnit") else UsdGeom.LinearUnits.centimeters
    return Scene(
        meshes=tuple(meshes), rigs=tuple(rigs), start_time=start, end_time=end, frames_per_second=tcps,
        meters_per_unit=meters, source_up_axis=up_axis, path=str(path),
    )


def _refuse(*_):
    """A value only USD's resolution gives (between a channel's own samples): not flat."""
    raise _NotFlat


# ---------------------------------------------------------------------------------------------
# Public API


def load(path) -> Scene:
    """Read a USD stage (.usd/.usda/.usdc/.usdz) into a ``Scene`` of plain animkit objects.

    Every ``Mesh`` prim becomes a ``Mesh``; those under a SkelRoot bound to a Skeleton get a
    ``Skin`` (and their rig in ``Scene.rigs``) and/or blend shapes. Bad bindings raise
    ``FormatError`` naming the prim and the field; a missing file ``InputError``.
    """
    return _read_scene(path)


def _read_scene(path, *, geometry=True):
    """``load``'s work; ``geometry=False`` leaves the meshes' faces, normals and UVs unread
    (see ``_read_mesh``), for callers that need the points only, and reads a flat file's
    specs without composing a stage (``_Flat``)."""
    layer = None
    if not geometry:
        try:
            layer = Sdf.Layer.FindOrOpen(os.fspath(path))
        except Tf.ErrorException:
            layer = None  # not readable: the stage's open below names the problem
        if layer is not None:
            try:
                return _flat_scene(layer, path)
            except (_NotFlat, FormatError, InputError):
                pass  # USD's path reads it (and reports what is wrong with it)
    # A layer found above stays open here: the stage reuses it rather than parsing it again.
    stage = _open(path)
    tcps = float(stage.GetTimeCodesPerSecond()) or 24.0
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    up = Z_UP_TO_Y_UP if up_axis == UsdGeom.Tokens.z else np.eye(4)
    rigs = _Rigs(tcps, up)
    meshes = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.Mesh):
            meshes.append(_read_mesh(prim, tcps, up, rigs.binding, rigs.xforms, geometry=geometry))
    start = end = None
    if stage.HasAuthoredTimeCodeRange():
        start, end = stage.GetStartTimeCode() / tcps, stage.GetEndTimeCode() / tcps
    return Scene(
        meshes=tuple(meshes), rigs=tuple(rigs.rigs), start_time=start, end_time=end,
        frames_per_second=tcps, meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        source_up_axis=up_axis, path=str(path),
    )


def time_codes(scene: Scene) -> np.ndarray:
    """Every integer time code of the scene's range (float64); see ``Scene.frame_times``."""
    return np.round(scene.frame_times() * scene.frames_per_second)


def bake(path, times=None, method=None, *, progress=None) -> dict:
    """World-space points of every mesh: prim path → ``(F, V, 3)`` float32.

    ``times``: USD time codes (default: every time code of the stage's range). ``method``: None
    for each mesh's own skinning method, or "lbs", "dqs", "cor". Evaluated by animkit (blend
    shapes, then skinning, then the skeleton's world transform), not by UsdSkel.
    ``progress`` is called with 1 per mesh baked.

    Only what the points need is read: the meshes' faces, normals and UVs are not (nor checked,
    as ``load`` checks them), except for "cor", whose centers of rotation need the triangles; nor
    the world transform of a skinned mesh (its points live in its skeleton's space). The skinned
    meshes of one rig are skinned together (``scene.evaluate_meshes``).
    """
    scene = _read_scene(path, geometry=method == "cor")
    codes = time_codes(scene) if times is None else np.atleast_1d(np.asarray(times, dtype=np.float64))
    return evaluate_meshes(scene, codes / scene.frames_per_second, method=method, progress=progress)


def usdskel_bake_stage(path, codes, *, skinning_method=None):
    """A stage over ``path`` (an anonymous root layer sublayering it) after
    ``UsdSkel.BakeSkinning`` over the time codes ``codes``; see ``usdskel_bake``."""
    asset = Sdf.Layer.FindOrOpen(str(path))
    if asset is None:
        raise FormatError(f"{path}: not a readable USD layer")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    # The root layer's rate decides how the sublayer's time codes map (USD scales a sublayer of
    # another rate): take the asset's, so that its samples stay at their own time codes.
    if asset.HasTimeCodesPerSecond():
        layer.timeCodesPerSecond = asset.timeCodesPerSecond
    if asset.HasFramesPerSecond():  # USD's fallback for an unauthored timeCodesPerSecond
        layer.framesPerSecond = asset.framesPerSecond
    layer.subLayerPaths.append(str(path))
    stage = Usd.Stage.Open(layer)
    if skinning_method is not None:
        for prim in stage.Traverse():
            if prim.HasAttribute("primvars:skel:jointIndices") or prim.IsA(UsdSkel.Root):
                prim.CreateAttribute("primvars:skel:skinningMethod", Sdf.ValueTypeNames.Token,
                                     variability=Sdf.VariabilityUniform).Set(skinning_method)
    if not UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(float(np.min(codes)), float(np.max(codes)))):
        raise FormatError(f"{path}: UsdSkel.BakeSkinning failed")
    return stage


def usd_worker_threads() -> int:
    """Threads USD's parallel loops (BakeSkinning skins its meshes' points in them) may use:
    Work's concurrency limit, every core unless ``PXR_WORK_THREAD_LIMIT`` sets fewer."""
    return int(Work.GetConcurrencyLimit())


def usdskel_bake(path, times=None, *, skinning_method=None):
    """USD's own evaluation of an asset, the anchor of tests and ``animkit bench usd``:
    ``UsdSkel.BakeSkinning`` on an anonymous layer that sublayers the asset (the file is never
    touched), read back as animkit would return it.

    Returns prim path → ``(points (F, V, 3) float64 world space y up, normals (F, N, 3) or None,
    baked (F,) bool)``; ``baked`` marks the frames BakeSkinning wrote a sample at (it bakes only
    the skeleton's own sample times and USD interpolates the points in between).
    ``skinning_method`` ("classicLinear" / "dualQuaternion") overrides the asset's on every
    skinned prim, in the anonymous layer. ``times``: USD time codes (default: every one of the
    stage's range).
    """
    codes = time_codes(load(path)) if times is None else np.atleast_1d(np.asarray(times, dtype=np.float64))
    stage = usdskel_bake_stage(path, codes, skinning_method=skinning_method)
    # The anonymous root layer has no upAxis of its own: the asset's decides.
    z_up = UsdGeom.GetStageUpAxis(Usd.Stage.Open(str(path))) == UsdGeom.Tokens.z
    up = Z_UP_TO_Y_UP[:3, :3] if z_up else np.eye(3)
    out = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh, xf = UsdGeom.Mesh(prim), UsdGeom.Xformable(prim)
        points, normals = [], []
        for c in (float(c) for c in codes):
            m = np.asarray(xf.ComputeLocalToWorldTransform(c))  # row vectors: p · M
            points.append(np.asarray(mesh.GetPointsAttr().Get(c), np.float64) @ m[:3, :3] + m[3, :3])
            n = mesh.GetNormalsAttr().Get(c)
            if n is not None and len(n):
                normals.append(np.asarray(n, np.float64) @ np.linalg.inv(m[:3, :3]).T)
        samples = set(mesh.GetPointsAttr().GetTimeSamples())
        baked = np.array([c in samples for c in codes]) if samples else np.ones(codes.size, bool)
        out[str(prim.GetPath())] = (np.stack(points) @ up.T, np.stack(normals) @ up.T if normals else None, baked)
    return out


def usdskel_skin_points(method, points, indices, weights, skin_xforms, *, serial=True):
    """``UsdSkel.SkinPoints`` over every frame as a callable, the anchor ``animkit bench skin``
    times against animkit's skinning on the same arrays.

    ``method`` "lbs" or "dqs"; ``points (V, 3)``, ``indices``/``weights (V, k)``, ``skin_xforms
    (F, J, 4, 4)`` column-vector skinning transforms (transposed here to USD's row vectors) and an
    identity geomBindTransform. The conversions to Vt arrays happen once, outside the callable;
    each call skins a fresh copy of the points per frame and returns the list of Vt arrays.
    """
    token = UsdSkel.Tokens.dualQuaternion if method == "dqs" else UsdSkel.Tokens.classicLinear
    idx = Vt.IntArray.FromNumpy(np.ascontiguousarray(indices, dtype=np.int32).ravel())
    w = Vt.FloatArray.FromNumpy(np.ascontiguousarray(weights, dtype=np.float32).ravel())
    frames = [_row_matrices(m) for m in skin_xforms]
    pts = np.ascontiguousarray(points, dtype=np.float32)
    identity, k = Gf.Matrix4d(1), int(np.shape(indices)[1])

    def run():
        out = []
        for m in frames:
            p = Vt.Vec3fArray.FromNumpy(pts)
            UsdSkel.SkinPoints(token, identity, m, idx, w, k, p, serial)
            out.append(p)
        return out

    return run


def _prim_path(name):
    """A mesh name → a valid absolute prim path (prim paths kept; other names sanitized under /Root)."""
    if isinstance(name, str) and name.startswith("/") and Sdf.Path.IsValidPathString(name):
        return Sdf.Path(name)
    ident = Tf.MakeValidIdentifier(str(name)) or "mesh"
    return Sdf.Path("/Root").AppendChild(ident)


def _writable_usd_path(path):
    path = Path(path)
    if path.suffix.lower() not in (".usda", ".usdc", ".usd"):
        raise InputError(f"path: {str(path)!r}: expected a .usda, .usdc or .usd file name")
    return path


def _new_stage(tmp, path, frames_per_second, meters_per_unit):
    """(layer, stage) of a new y-up layer at ``tmp`` (the atomic stand-in for ``path``)."""
    layer = Sdf.Layer.CreateNew(str(tmp))
    if layer is None:
        raise InputError(f"path: cannot create a USD layer at {str(path)!r}")
    stage = Usd.Stage.Open(layer)
    stage.SetTimeCodesPerSecond(float(frames_per_second))
    stage.SetFramesPerSecond(float(frames_per_second))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    return layer, stage


def write_point_cache(path, meshes, times, *, faces, normals=None, frames_per_second=24.0,
                      meters_per_unit=0.01, progress=None):
    """Write meshes with time-sampled points (and normals) as a USD stage usdview opens.

    ``meshes``: name → ``(F, V, 3)`` positions (world space, y up). A name that is a prim path
    (``"/Root/Mesh"``, as ``bake`` returns) is kept; any other name becomes ``/Root/<name>``.
    ``times``: ``(F,)`` **seconds** of the frames (animkit's convention); they are written at USD
    time codes ``times · frames_per_second``. ``faces``: one ``(T, 3)`` array shared by every mesh,
    or name → ``(T, 3)``. ``normals``: optional name → ``(F, V, 3)`` (vertex interpolation).
    ``meters_per_unit`` is written as stage metadata (default: USD's own fallback, 0.01; pass
    the source's ``Scene.meters_per_unit``). The stage is y up. The format follows the extension
    (.usda text, .usdc/.usd crate); the file appears complete or not at all. ``progress`` is
    called with 1 per frame written.
    """
    path = _writable_usd_path(path)
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    if t.ndim != 1 or not np.isfinite(t).all():
        raise InputError(f"times: expected finite seconds of shape (F,), got shape {t.shape}")
    codes = t * float(frames_per_second)
    if t.size > 1 and not (np.diff(codes) > 0).all():
        raise InputError("times: expected strictly increasing times (one USD time sample per frame)")
    items = []
    for name, positions in dict(meshes).items():
        p = np.asarray(positions, dtype=np.float32)
        if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] != t.size:
            raise InputError(f"meshes[{name!r}]: expected ({t.size}, V, 3) positions (one frame per time), got {p.shape}")
        if isinstance(faces, dict) and name not in faces:
            raise InputError(f"faces: no triangles for mesh {name!r} (give one (T, 3) array for all, or one per name)")
        f = np.asarray(faces[name] if isinstance(faces, dict) else faces)
        if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
            raise InputError(f"faces[{name!r}]: expected integer (T, 3) triangles, got {f.dtype} {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= p.shape[1]):
            raise InputError(f"faces[{name!r}]: indices must lie in [0, {p.shape[1]})")
        n = None if normals is None or normals.get(name) is None else np.asarray(normals[name], dtype=np.float32)
        if n is not None and n.shape != p.shape:
            raise InputError(f"normals[{name!r}]: expected the positions' shape {p.shape}, got {n.shape}")
        if not np.isfinite(p).all():
            raise InputError(f"meshes[{name!r}]: positions are not all finite")
        items.append((_prim_path(name), p, f.astype(np.int32), n))
    with atomic_path(path) as tmp:
        layer, stage = _new_stage(tmp, path, frames_per_second, meters_per_unit)
        stage.SetStartTimeCode(float(codes[0]))
        stage.SetEndTimeCode(float(codes[-1]))
        written = []
        for prim_path, p, f, n in items:
            for ancestor in reversed(list(prim_path.GetParentPath().GetPrefixes())):
                if not stage.GetPrimAtPath(ancestor):
                    UsdGeom.Xform.Define(stage, ancestor)
            mesh = UsdGeom.Mesh.Define(stage, prim_path)
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(f.shape[0], 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1)))
            lo, hi = p.min(axis=1), p.max(axis=1)  # per-frame extents, all frames at once
            written.append((mesh.CreatePointsAttr(), p, mesh.CreateExtentAttr(), np.stack([lo, hi], axis=1),
                            None if n is None else mesh.CreateNormalsAttr(), n))
            if n is not None:
                mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        if items:
            stage.SetDefaultPrim(stage.GetPrimAtPath(items[0][0].GetPrefixes()[0]))
        with Sdf.ChangeBlock():
            # USD has no bulk time-sample setter: one Set per frame and attribute.
            for i, code in enumerate(codes):
                for points_attr, p, extent_attr, ext, normals_attr, n in written:
                    points_attr.Set(Vt.Vec3fArray.FromNumpy(p[i]), code)
                    extent_attr.Set(Vt.Vec3fArray.FromNumpy(ext[i]), code)
                    if normals_attr is not None:
                        normals_attr.Set(Vt.Vec3fArray.FromNumpy(n[i]), code)
                if progress is not None:
                    progress(1)
        layer.Save()
    return path


def _joint_paths(skeleton):
    """UsdSkel joint paths of ``skeleton``'s joints (stored order): UsdSkel reads the hierarchy
    from the paths ("a/b" is a child of "a"), so a name that is not already its parent's path
    plus one component becomes that (made a valid identifier)."""
    paths = []
    for name, parent in zip(skeleton.names, skeleton.parents.tolist()):
        prefix = "" if parent < 0 else paths[parent] + "/"
        own = name.rsplit("/", 1)[-1]
        paths.append(name if name == prefix + own and Sdf.Path.IsValidIdentifier(own)
                     else prefix + (Tf.MakeValidIdentifier(own) or "joint"))
    if len(set(paths)) != len(paths):
        raise InputError("skeleton: joint names do not give distinct UsdSkel joint paths (siblings of one name)")
    return paths


def write_skinned_mesh(path, points, faces, skeleton, indices, weights, clip=None, *, method="lbs",
                       frames_per_second=24.0, meters_per_unit=0.01, parts=None):
    """Write one skinned mesh with its skeleton (and animation) as a UsdSkel asset that
    ``load`` — and usdview, ``UsdSkel.BakeSkinning`` — read back.

    ``points (V, 3)`` bind-pose points (they are the skeleton space's: the geomBindTransform is
    the identity), ``faces (T, 3)`` triangles, ``skeleton`` an animkit Skeleton (written in its
    stored order; joint paths follow its parents), ``indices``/``weights (V, k)`` influences in
    that order, ``clip`` an animkit Clip (keys written at time codes ``times · frames_per_second``)
    or None for the rest pose. ``method`` "lbs" or "dqs" becomes
    ``primvars:skel:skinningMethod``. Layout: SkelRoot ``/Root`` with ``Skeleton``,
    ``Skeleton/Animation`` and ``Mesh``; y up. The file appears complete or not at all.

    ``parts``: a character authored in pieces. A sequence of index arrays into ``faces``; part
    ``k`` becomes its own mesh ``/Root/Mesh_<k>`` (instead of ``Mesh``) with the points its
    faces use, in their order, and their influences.
    """
    from animkit.anim.influences import check_influences

    path = _writable_usd_path(path)
    if method not in ("lbs", "dqs"):
        raise InputError(f"method: expected 'lbs' or 'dqs' (what UsdSkel can store), got {method!r}")
    p = np.asarray(points, dtype=np.float32)
    if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
        raise InputError(f"points: expected finite (V, 3) bind-pose points, got shape {p.shape}")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu" or (f.size and (f.min() < 0 or f.max() >= p.shape[0])):
        raise InputError(f"faces: expected (T, 3) integer triangles indexing the {p.shape[0]} points")
    idx, w = check_influences(indices, weights, joint_count=skeleton.joint_count, vertex_count=p.shape[0])
    meshes = [("Mesh", p, f, idx, w)]
    if parts is not None:
        meshes = []
        for k, part in enumerate(parts):
            rows = np.asarray(part)
            if rows.ndim != 1 or rows.dtype.kind not in "iu" or (rows.size and (rows.min() < 0 or rows.max() >= f.shape[0])):
                raise InputError(f"parts[{k}]: expected a 1-D integer array of face indices in [0, {f.shape[0]})")
            used, corners = np.unique(f[rows], return_inverse=True)
            meshes.append((f"Mesh_{k}", p[used], corners.reshape(-1, 3), idx[used], w[used]))
    joints = _joint_paths(skeleton)
    if clip is not None:
        missing = [n for n in clip.joint_names if n not in set(skeleton.names)]
        if missing:
            raise InputError(f"clip: joint {missing[0]!r} is not a joint of the skeleton")
    fps = float(frames_per_second)
    with atomic_path(path) as tmp:
        layer, stage = _new_stage(tmp, path, fps, meters_per_unit)
        root = UsdSkel.Root.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())
        skel = UsdSkel.Skeleton.Define(stage, "/Root/Skeleton")
        skel.CreateJointsAttr(Vt.TokenArray(joints))
        skel.CreateBindTransformsAttr(_row_matrices(skeleton.bind_transforms))
        skel.CreateRestTransformsAttr(_row_matrices(skeleton.rest_transforms))
        if clip is not None:
            codes = clip.times * fps
            stage.SetStartTimeCode(float(codes[0]))
            stage.SetEndTimeCode(float(codes[-1]))
            anim = UsdSkel.Animation.Define(stage, "/Root/Skeleton/Animation")
            anim.CreateJointsAttr(Vt.TokenArray([joints[skeleton.index(n)] for n in clip.joint_names]))
            quats = clip.rotations if _QUAT_BUFFER_IS_XYZW else clip.rotations[..., [3, 0, 1, 2]]
            channels = [(anim.CreateTranslationsAttr(), Vt.Vec3fArray, clip.translations.astype(np.float32)),
                        (anim.CreateRotationsAttr(), Vt.QuatfArray, np.ascontiguousarray(quats, dtype=np.float32)),
                        (anim.CreateScalesAttr(), Vt.Vec3hArray, clip.scales.astype(np.float16))]
            with Sdf.ChangeBlock():
                # USD has no bulk time-sample setter: one Set per key and channel.
                for i, code in enumerate(codes.tolist()):
                    for attr, kind, values in channels:
                        attr.Set(kind.FromNumpy(values[i]), code)
            UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        for name, mp, mf, midx, mw in meshes:
            mesh = UsdGeom.Mesh.Define(stage, f"/Root/{name}")
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(mp)))
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(mf.shape[0], 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(mf, dtype=np.int32).reshape(-1)))
            binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
            binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
            k = midx.shape[1]
            binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(midx).reshape(-1)))
            binding.CreateJointWeightsPrimvar(False, k).Set(
                Vt.FloatArray.FromNumpy(np.ascontiguousarray(mw, dtype=np.float32).reshape(-1)))
            binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
            if method == "dqs":
                binding.CreateSkinningMethodAttr().Set(UsdSkel.Tokens.dualQuaternion)
        layer.Save()
    return path
