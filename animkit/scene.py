"""What a scene holds, and which work evaluating it needs.

A ``Scene`` is what an importer (``animkit.io.usd.load``) hands to the rest of animkit: plain,
frozen dataclasses of NumPy arrays in animkit's conventions (column vectors, (x, y, z, w)
quaternions, y up, seconds). Nothing here knows about USD.

- ``Mesh``: triangulated connectivity, rest points, normals/UVs, optional time-sampled points (a
  point cache), its world transform over time, and optionally a ``Skin`` and blend shapes.
- ``Rig``: one skeleton instance: a ``Skeleton``, its ``Clip`` (or None for the rest pose) and
  the skeleton's world transform over time.
- ``TransformTrack``: a transform sampled at key times (held at the ends).

``evaluate(scene, mesh, times)`` turns one mesh into world-space points ``(F, V, 3)`` float32 —
blend shapes first, then skinning (LBS, DQS or CoR), then the rig's world transform — doing only
the work the mesh needs (no skinning for a mesh without a skin, no blend shapes when every weight
is 0, only the joints some vertex is bound to). ``evaluate_meshes(scene, times)`` does it for every
mesh, skinning the meshes of one rig that allow it in one call (same results, bit for bit).
"""

from __future__ import annotations

import dataclasses
import weakref

import numpy as np

from animkit import native
from animkit.errors import InputError

#: Skinning methods ``evaluate`` accepts; None means the asset's own.
METHODS = ("lbs", "dqs", "cor")

#: Interpolations of per-mesh data kept by importers: one value per point, or one per face corner
#: (in face-vertex order; ``Mesh.corners`` says which corners make each triangle).
VERTEX, CORNER = "vertex", "faceVarying"


@dataclasses.dataclass(frozen=True, eq=False)
class TransformTrack:
    """A transform over time: ``times (K,)`` seconds (strictly increasing, K ≥ 1) and
    ``matrices (K, 4, 4)`` float64 column-vector affine transforms.

    Between keys the matrices are interpolated entry by entry (exact at the keys; the USD
    importer keys every authored sample and every whole time code between them, so a bake at
    time codes is exact). Held at the ends.
    """

    times: np.ndarray
    matrices: np.ndarray

    def __post_init__(self):
        times = np.atleast_1d(np.asarray(self.times, dtype=np.float64))
        m = np.asarray(self.matrices, dtype=np.float64).reshape(-1, 4, 4)
        if times.ndim != 1 or m.shape[0] != times.shape[0] or times.shape[0] < 1:
            raise InputError(f"matrices: expected ({times.shape[0]}, 4, 4) (one per key time), got {m.shape}")
        if times.shape[0] > 1 and not (np.diff(times) > 0).all():
            raise InputError("times: expected strictly increasing key times")
        times.flags.writeable = False
        m.flags.writeable = False
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "matrices", m)

    @classmethod
    def constant(cls, matrix=None):
        return cls(np.zeros(1), np.eye(4) if matrix is None else matrix)

    @property
    def is_constant(self) -> bool:
        return self.times.shape[0] == 1

    def at(self, times) -> np.ndarray:
        """Matrices ``(F, 4, 4)`` at ``times (F,)`` seconds."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if self.is_constant:
            return np.broadcast_to(self.matrices[0], (t.shape[0], 4, 4))
        return _interpolate(self.times, self.matrices, t)

    def then(self, matrix) -> "TransformTrack":
        """``matrix @ self`` at every key (e.g. the z-up → y-up conversion)."""
        return TransformTrack(self.times, np.asarray(matrix, dtype=np.float64) @ self.matrices)


@dataclasses.dataclass(frozen=True, eq=False)
class Rig:
    """A skeleton instance: ``skeleton`` (animkit.anim.skeleton.Skeleton), ``clip``
    (animkit.anim.clip.Clip, or None: the rest pose), ``local_to_world`` (TransformTrack: skeleton
    space → world) and ``path`` (the source's name for it)."""

    path: str
    skeleton: object
    clip: object | None
    local_to_world: TransformTrack


@dataclasses.dataclass(frozen=True, eq=False)
class Skin:
    """How a mesh is bound to a rig.

    Fields:
      influences     animkit.anim.influences.Influences, one row per point, indices in the
                     rig's Skeleton's *stored* order
      geom_bind      (4, 4) float64: mesh space → skeleton space at bind time, applied first
      method         "lbs" or "dqs": the asset's own skinning method
    """

    influences: object
    geom_bind: np.ndarray
    method: str = "lbs"

    def __post_init__(self):
        infl = self.influences
        # Computed once: the joints some point is bound to with a non-zero weight (sorted; a
        # bincount of the validated, non-negative indices, counting only non-zero weights, is
        # ~10x faster than np.unique's hash and ~2x faster than selecting those slots first).
        idx = infl.indices.ravel()
        counts = np.bincount(idx, weights=(infl.weights.ravel() != 0)) if idx.size else np.zeros(0)
        used = np.flatnonzero(counts).astype(infl.indices.dtype)
        used.flags.writeable = False
        object.__setattr__(self, "_used", used)

    def used_joints(self) -> np.ndarray:
        """Indices of the skeleton joints some point is bound to with a non-zero weight (the
        only ones whose transforms skinning needs)."""
        return self._used


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """One polygon mesh, triangulated.

    Fields:
      path            name (USD prim path)
      points          (V, 3) float32 rest points in the mesh's own space
      faces           (T, 3) int32 triangles, counter-clockwise seen from the front
      triangle_face   (T,) int32 source polygon of each triangle
      corners         (T, 3) int32 face-corner (face-vertex) index of each triangle corner, to
                      look up CORNER-interpolated data
      corner_points   (C,) int32 point of each face corner (USD faceVertexIndices)
      normals         (V, 3) or (C, 3) float32 unit normals, or None; ``normals_interpolation``
                      VERTEX or CORNER
      uvs             (V, 2) or (C, 2) float32, or None; ``uvs_interpolation``
      point_times     (K,) seconds of time-sampled points (a point cache), or None
      point_samples   (K, V, 3) float32, or None
      normal_samples  (K, V|C, 3) float32 time-sampled normals, or None
      local_to_world  TransformTrack: mesh space → world (unused by skinned points, which live in
                      the skeleton's space)
      rig             index into ``Scene.rigs`` of the rig bound to the mesh (its clip drives the
                      blend shapes; with a ``skin`` its skeleton deforms the points), or None
      skin            Skin or None
      blend_shapes    tuple of animkit.anim.blendshapes.BlendShape (their ``name`` is the channel
                      the rig's clip drives)
    """

    path: str
    points: np.ndarray
    faces: np.ndarray
    triangle_face: np.ndarray
    corners: np.ndarray
    corner_points: np.ndarray
    local_to_world: TransformTrack
    normals: np.ndarray | None = None
    normals_interpolation: str = VERTEX
    uvs: np.ndarray | None = None
    uvs_interpolation: str = VERTEX
    point_times: np.ndarray | None = None
    point_samples: np.ndarray | None = None
    normal_samples: np.ndarray | None = None
    rig: int | None = None
    skin: Skin | None = None
    blend_shapes: tuple = ()

    @property
    def vertex_count(self) -> int:
        return self.points.shape[0]

    @property
    def is_point_cache(self) -> bool:
        return self.point_samples is not None

    @property
    def is_skinned(self) -> bool:
        return self.skin is not None


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """Everything an importer read.

    Fields:
      meshes               tuple of Mesh
      rigs                 tuple of Rig (``Mesh.rig`` indexes it)
      start_time, end_time seconds of the source's frame range (None when it has none)
      frames_per_second    the source's time codes per second (USD ``timeCodesPerSecond``)
      meters_per_unit      carried along, never applied (see data_formats/README.md)
      source_up_axis       "Y" or "Z": what the source used; the scene is always y up
      path                 where it came from
    """

    meshes: tuple
    rigs: tuple = ()
    start_time: float | None = None
    end_time: float | None = None
    frames_per_second: float = 24.0
    meters_per_unit: float = 0.01
    source_up_axis: str = "Y"
    path: str = ""

    def mesh(self, path) -> Mesh:
        for m in self.meshes:
            if m.path == path:
                return m
        names = ", ".join(m.path for m in self.meshes) or "none"
        raise InputError(f"mesh: {path!r} is not a mesh of {self.path or 'the scene'} (meshes: {names})")

    def frame_times(self) -> np.ndarray:
        """Seconds of every frame of the source's range; without a range, of the span of its
        clips' and point caches' keys (at ``frames_per_second``); else the single time 0."""
        fps = self.frames_per_second
        if self.start_time is not None:
            first, last = round(self.start_time * fps), round(self.end_time * fps)
        else:
            keys = [r.clip.times for r in self.rigs if r.clip is not None]
            keys += [m.point_times for m in self.meshes if m.point_times is not None]
            if not keys:
                return np.zeros(1)
            span = np.concatenate(keys) * fps
            first, last = int(np.floor(span.min())), int(np.ceil(span.max()))
        return np.arange(first, max(first, last) + 1, dtype=np.float64) / fps

    def blend_shape_weights(self, mesh: Mesh, times) -> np.ndarray:
        """``(F, S)`` weights of the mesh's blend shapes at ``times``: the rig clip's channels of
        the same names, 0 for a shape no channel drives."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        weights = np.zeros((t.shape[0], len(mesh.blend_shapes)))
        clip = self.rigs[mesh.rig].clip if mesh.rig is not None else None
        if clip is None or not clip.blend_shape_names or not mesh.blend_shapes:
            return weights
        channel = {n: i for i, n in enumerate(clip.blend_shape_names)}
        driven = [(s, channel[b.name]) for s, b in enumerate(mesh.blend_shapes) if b.name in channel]
        if driven:
            sampled = _channel_weights(clip, t)
            for s, c in driven:
                weights[:, s] = sampled[:, c]
        return weights


def _interpolate(keys, values, t):
    """Linear interpolation of ``values (K, ...)`` keyed at ``keys (K,)`` at ``t (F,)``, held at
    the ends, and bit-exact at the keys themselves (a bake at the authored times reproduces
    the authored values)."""
    count = keys.shape[0]
    if count == 1:
        return np.broadcast_to(values[0], (t.shape[0],) + values.shape[1:])
    i = np.clip(np.searchsorted(keys, t, side="right") - 1, 0, count - 2)
    s = np.clip((t - keys[i]) / (keys[i + 1] - keys[i]), 0.0, 1.0)
    s = s.reshape(s.shape + (1,) * (values.ndim - 1)).astype(values.dtype)
    out = values[i] + s * (values[i + 1] - values[i])
    hit = np.searchsorted(keys, t).clip(0, count - 1)
    exact = keys[hit] == t
    out[exact] = values[hit[exact]]
    return out


def _channel_weights(clip, t):
    """Blend-shape channel weights of ``clip`` at ``t`` (linear, held at the ends)."""
    return _interpolate(clip.times, np.asarray(clip.blend_shape_weights), t)


def _check_method(method):
    if method is not None and method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)} or None (the asset's own), got {method!r}")


def _times(times):
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    if t.ndim != 1 or not np.isfinite(t).all():
        raise InputError(f"times: expected finite seconds of shape (F,), got shape {t.shape}")
    return t


def evaluate(scene: Scene, mesh: Mesh, times, *, method=None, normals=False, progress=None):
    """World-space points ``(F, V, 3)`` float32 of ``mesh`` at ``times`` (seconds).

    Order of work (UsdSkel's): blend shapes on the rest (or time-sampled) points, then skinning
    in skeleton space (geom-bind transform applied first), then the rig's skeleton-to-world
    transform; an unskinned mesh is placed by its own ``local_to_world``. ``method`` None uses the
    asset's own skinning method, else "lbs", "dqs" or "cor" (centers of rotation are computed once
    per rig and cached by animkit.anim.cor).

    With ``normals=True`` returns ``(points, normals)``; normals are ``(F, V, 3)`` or, for CORNER
    normals, ``(F, C, 3)`` float32 (None when the mesh has none). ``progress`` is called with 1
    when the mesh is done.
    """
    _check_method(method)
    t = _times(times)
    frames = t.shape[0]
    want_normals = normals and (mesh.normals is not None or mesh.normal_samples is not None)

    if mesh.point_samples is not None:
        base = _interpolate(mesh.point_times, mesh.point_samples, t)
        base_n = None
        if want_normals:
            base_n = (_interpolate(mesh.point_times, mesh.normal_samples, t)
                      if mesh.normal_samples is not None else np.broadcast_to(mesh.normals, (frames,) + mesh.normals.shape))
    else:
        base = np.broadcast_to(mesh.points, (frames,) + mesh.points.shape)
        base_n = np.broadcast_to(mesh.normals, (frames,) + mesh.normals.shape) if want_normals else None

    pts, nrm = _apply_blend_shapes(scene, mesh, t, base, base_n)

    if mesh.skin is None:
        world = mesh.local_to_world.at(t)
        out = _transform(world, pts)
        out_n = None if nrm is None else _transform_normals(world, nrm)
    else:
        out, out_n = _skin(scene, mesh, t, pts, nrm, method)
    if progress is not None:
        progress(1)
    out = np.ascontiguousarray(out, dtype=np.float32)
    if not normals:
        return out
    return out, (None if out_n is None else np.ascontiguousarray(out_n, dtype=np.float32))


def _apply_blend_shapes(scene, mesh, t, base, base_n):
    if not mesh.blend_shapes:
        return base, base_n
    weights = scene.blend_shape_weights(mesh, t)
    if not weights.any():
        return base, base_n  # every shape at weight 0: nothing to do
    from animkit.anim.blendshapes import apply_blend_shapes

    vertex_n = base_n is not None and mesh.normals_interpolation == VERTEX
    if mesh.point_samples is None:
        # One rest shape for every frame: morph it once for all frames.
        if vertex_n:
            return apply_blend_shapes(mesh.points, mesh.blend_shapes, weights, normals=mesh.normals)
        return apply_blend_shapes(mesh.points, mesh.blend_shapes, weights), base_n
    # Time-sampled points: the shapes' displacement, added to each frame's points.
    delta = apply_blend_shapes(np.zeros_like(mesh.points), mesh.blend_shapes, weights)
    return base + delta, base_n


def _transform(m, p):
    """Points ``(F, N, 3)`` by matrices ``(F, 4, 4)`` (column vectors), in the points' precision
    (a batched matmul; float32 points stay float32, which is what the result is stored as).
    Identity transforms, the usual case of a point cache, cost nothing."""
    m = np.asarray(m)
    if (m == np.eye(4)).all():
        return p
    dtype = p.dtype if p.dtype in (np.float32, np.float64) else np.float64
    return p @ m[:, :3, :3].transpose(0, 2, 1).astype(dtype) + m[:, None, :3, 3].astype(dtype)


def _transform_normals(m, n):
    inv_t = np.linalg.inv(np.asarray(m)[:, :3, :3]).transpose(0, 2, 1)
    out = np.einsum("fij,fnj->fni", inv_t, n, optimize=True)
    length = np.linalg.norm(out, axis=-1, keepdims=True)
    return out / np.where(length > 0, length, 1)


def _skin_fn(method, skinning):
    """One calling convention for the three methods (CoR also takes the centers)."""
    if method == "cor":
        return lambda p, i, w, xf, *, centers, **kw: skinning.cor(p, i, w, xf, centers, **kw)
    fn = skinning.lbs if method == "lbs" else skinning.dqs
    return lambda p, i, w, xf, *, centers, **kw: fn(p, i, w, xf, **kw)


def _static(a):
    """The one frame of an array broadcast over frames (stride 0), else None."""
    return a[0] if a is not None and a.ndim == 3 and a.strides[0] == 0 else None


def _take(a, rows):
    """``a[:, rows]`` that stays a broadcast view when ``a`` is one."""
    one = _static(a)
    if one is None:
        return a[:, rows]
    return np.broadcast_to(one[rows], (a.shape[0], len(rows)) + one.shape[1:])


def _skin_frames(fn, pts, nrm, idx, w, xf, centers):
    """Skin points ``(F, N, 3)`` (and normals) with ``xf (F, J, 4, 4)`` in one call: points and
    normals the same every frame (the common case: no blend shapes, no point samples) go in as
    one ``(N, 3)`` set (the skinning functions' static fast path), per-frame ones as they are."""
    p0, n0 = _static(pts), _static(nrm)
    kw = {} if nrm is None else {"normals": nrm if n0 is None else n0}
    result = fn(pts if p0 is None else p0, idx, w, xf, centers=centers, threads=native.default_threads(), **kw)
    return result if nrm is not None else (result, None)


def _to_bind_space(matrix, a, *, normals=False):
    """Points (or normals: inverse transpose, §4.1.7) ``(F, N, 3)`` by one 4×4, keeping a
    frame-broadcast input broadcast (the work is done once). The identity (the usual
    geomBindTransform) returns float32 input as it is, which is exactly what it computes."""
    if a.dtype == np.float32 and (matrix == np.eye(4)).all():
        return a
    one = _static(a)
    src = a if one is None else one
    m = np.linalg.inv(matrix[:3, :3]).T if normals else matrix[:3, :3]
    out = src @ m.T.astype(np.float64)
    if not normals:
        out = out + matrix[:3, 3]
    out = out.astype(np.float32)
    return out if one is None else np.broadcast_to(out, a.shape)


def _rig_xforms(scene, mesh, t, method, used):
    """``(xf (F, J, 4, 4), fold, skel_to_world (F, 4, 4))``: the skinning transforms of
    ``mesh``'s rig at ``t`` for the joints ``used`` (any others inert), premultiplied by the
    skeleton's world transform when ``fold`` (then skinned points are world points), else
    ``skel_to_world`` is still to be applied to them."""
    rig = scene.rigs[mesh.rig]
    skeleton = rig.skeleton
    track = rig.local_to_world
    skel_to_world = track.at(t)
    # world = skelLocalToWorld · skinned. Folded into the joints' transforms (J matrices instead
    # of V points per frame) where that is exact: always for LBS (linear in the transforms); for
    # DQS/CoR when the skeleton's world transform is rigid (a rotation maps the blended unit
    # dual quaternion of the joints onto that of the rotated joints).
    fold = method == "lbs" or _is_rigid(track.matrices if track.is_constant else skel_to_world)
    to_world = None
    if fold and not (track.is_constant and (track.matrices[0] == np.eye(4)).all()):
        to_world = track.matrices[0] if track.is_constant else skel_to_world
    if rig.clip is None:
        local = skeleton.rest_transforms[None]
        xf = skeleton.skinning_transforms(skeleton.world_transforms(local, joints=used), joints=used)
        xf = np.where(np.isnan(xf), np.eye(4), xf)
        if to_world is not None:
            xf = (to_world if to_world.ndim == 2 else to_world[:, None]) @ xf
        xf = np.broadcast_to(xf, (t.shape[0],) + xf.shape[1:])
    else:
        xf = _pose(scene, mesh, t, to_world)
    return xf, fold, skel_to_world


def _skin(scene, mesh, t, pts, nrm, method):
    from animkit.anim import skinning

    skin = mesh.skin
    method = method or skin.method
    xf, fold, skel_to_world = _rig_xforms(scene, mesh, t, method, skin.used_joints())
    # geomBindTransform first: mesh space → skeleton space at bind time.
    bound = _to_bind_space(skin.geom_bind, pts)
    bound_n = None if nrm is None else _to_bind_space(skin.geom_bind, nrm, normals=True)
    idx, w = skin.influences.indices, skin.influences.weights
    centers = None
    if method == "cor":
        from animkit.anim.cor import centers_of_rotation

        rest = _static(bound) if _static(bound) is not None else bound[0]
        centers = centers_of_rotation(rest, mesh.faces, idx, w)
    fn = _skin_fn(method, skinning)
    corner_n = nrm is not None and mesh.normals_interpolation == CORNER
    skinned, skinned_n = _skin_frames(fn, bound, None if corner_n else bound_n, idx, w, xf, centers)
    if corner_n:
        # Face-varying normals follow the influences of the point each corner belongs to (as
        # UsdSkel skins them): skin the corners as points of their own.
        cp = mesh.corner_points
        _, skinned_n = _skin_frames(fn, _take(bound, cp), bound_n, idx[cp], w[cp], xf,
                                    None if centers is None else centers[cp])
    if fold:
        return skinned, skinned_n
    out = _transform(skel_to_world, skinned)
    out_n = None if skinned_n is None else _transform_normals(skel_to_world, skinned_n)
    return out, out_n


def evaluate_meshes(scene: Scene, times, *, method=None, progress=None) -> dict:
    """World-space points of every mesh of ``scene``: path → ``(F, V, 3)`` float32, each what
    ``evaluate(scene, mesh, times, method=method)`` returns.

    The skinned meshes of one rig that share the skinning method (LBS or DQS) and the number of
    influences per point, and have no blend shapes or time-sampled points (a character's usual
    parts), are skinned in one call: one set of influences for all of them, one pass of the
    kernel (a vertex's result depends on its own influences only, so it is the same); their
    arrays are then views of that call's ``(F, ΣV, 3)`` result, not each C-contiguous.
    ``progress`` is called with 1 per mesh.
    """
    _check_method(method)
    t = _times(times)
    groups = {}
    for mesh in scene.meshes:
        chosen = method or (mesh.skin.method if mesh.skin is not None else None)
        if mesh.skin is not None and chosen != "cor" and not mesh.blend_shapes and mesh.point_samples is None:
            infl = mesh.skin.influences
            groups.setdefault((mesh.rig, chosen, infl.indices.shape[1]), []).append(mesh)
    together = {}
    for (_, chosen, _), members in groups.items():
        if len(members) > 1:
            together.update(zip((id(m) for m in members), _skin_together(scene, members, t, chosen)))
    out = {}
    for mesh in scene.meshes:
        if id(mesh) in together:
            out[mesh.path] = together[id(mesh)]
            if progress is not None:
                progress(1)
        else:
            out[mesh.path] = evaluate(scene, mesh, t, method=method, progress=progress)
    return out


def _skin_together(scene, meshes, t, method):
    """World points of ``meshes`` (skinned, one rig, one method, one influence count, no blend
    shapes, rest points only) by one skinning call over all their points."""
    from animkit.anim import skinning

    frames = t.shape[0]
    used = np.unique(np.concatenate([m.skin.used_joints() for m in meshes]))
    xf, fold, skel_to_world = _rig_xforms(scene, meshes[0], t, method, used)
    # The same per-mesh geomBindTransform step as evaluate's, on each mesh's one rest frame.
    bound = np.concatenate([_static(_to_bind_space(m.skin.geom_bind, np.broadcast_to(m.points, (frames,) + m.points.shape)))
                            for m in meshes])
    idx = np.concatenate([m.skin.influences.indices for m in meshes])
    w = np.concatenate([m.skin.influences.weights for m in meshes])
    skinned, _ = _skin_frames(_skin_fn(method, skinning), np.broadcast_to(bound, (frames,) + bound.shape), None,
                              idx, w, xf, None)
    ends = np.cumsum([m.vertex_count for m in meshes]).tolist()
    if not fold:
        return [np.ascontiguousarray(_transform(skel_to_world, np.ascontiguousarray(skinned[:, a:b])), dtype=np.float32)
                for a, b in zip([0] + ends[:-1], ends)]
    # Views of the one result (a copy per mesh would cost a tenth of the skinning).
    return [skinned[:, a:b] for a, b in zip([0] + ends[:-1], ends)]


#: rig → (key, skinning transforms) of its last evaluation, and scene → {rig index: joints its
#: skinned meshes use}: the meshes of one character share one evaluation of their rig.
_POSES = weakref.WeakKeyDictionary()
_RIG_JOINTS = weakref.WeakKeyDictionary()


def _pose(scene, mesh, t, to_world):
    """Skinning transforms ``(F, J, 4, 4)`` of ``mesh``'s rig's clip at ``t`` (premultiplied by
    ``to_world`` when given) for the joints any skinned mesh of the scene bound to it uses; the
    other joints get the identity (any finite matrix keeps them inert: weight 0). Memoized for
    the rig's last times and ``to_world``, so a bake of several meshes evaluates it once."""
    rig_index = mesh.rig
    rig = scene.rigs[rig_index]
    if not any(m is mesh for m in scene.meshes):
        # A mesh from elsewhere: its joints are not in the scene's union.
        return rig.skeleton.evaluate(rig.clip, t, joints=mesh.skin.used_joints(), to_world=to_world, fill=np.eye(4))
    by_rig = _RIG_JOINTS.setdefault(scene, {})
    joints = by_rig.get(rig_index)
    if joints is None:
        # A mask over the skeleton's joints: sorted and unique by construction.
        mask = np.zeros(rig.skeleton.joint_count, dtype=bool)
        for m in scene.meshes:
            if m.rig == rig_index and m.skin is not None:
                mask[m.skin.used_joints()] = True
        joints = by_rig[rig_index] = np.flatnonzero(mask)
    # The joints are part of the key: another scene may hold the same rig with other meshes.
    key = (t.tobytes(), None if to_world is None else np.asarray(to_world).tobytes(), joints.tobytes())
    cached = _POSES.get(rig)
    if cached is not None and cached[0] == key:
        return cached[1]
    xf = rig.skeleton.evaluate(rig.clip, t, joints=joints, to_world=to_world, fill=np.eye(4))
    xf.flags.writeable = False  # shared by the rig's meshes
    _POSES[rig] = (key, xf)
    return xf


def _is_rigid(m, tol=1e-9):
    """Whether every ``(F, 4, 4)`` is a rotation plus translation (to ``tol``)."""
    a = np.asarray(m)[:, :3, :3]
    gram = np.einsum("fki,fkj->fij", a, a)
    return bool(np.abs(gram - np.eye(3)).max() <= tol and (np.linalg.det(a) > 0).all())
