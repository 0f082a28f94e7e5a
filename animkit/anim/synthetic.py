"""Rigs generated in code (no data files): the two-bone cylinder of the skinning tests and
benchmark (twist and bend), a long joint chain for throughput figures, and the volume of a
closed mesh (divergence theorem) that the twist and bend measurements use.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from animkit.anim.clip import Clip
from animkit.anim.skeleton import Skeleton
from animkit.errors import InputError
from animkit.math import quat, xform


@dataclasses.dataclass(frozen=True, eq=False)
class SyntheticRig:
    """A closed tube along +x bound to a chain of joints (stored order = chain order)."""

    points: np.ndarray      # (V, 3) float32 bind pose
    faces: np.ndarray       # (T, 3) int32, counter-clockwise seen from outside
    skeleton: Skeleton
    indices: np.ndarray     # (V, k) int32
    weights: np.ndarray     # (V, k) float32, each row sums to 1


def closed_mesh_volume(positions, faces):
    """Signed volume of a closed triangle mesh, ``(...)`` for positions ``(..., V, 3)``: the
    divergence theorem, Σ_t p0 · (p1 × p2) / 6 (positive for outward, counter-clockwise faces)."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces)
    if p.ndim < 2 or p.shape[-1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"positions/faces: expected (..., V, 3) and (T, 3), got {p.shape} and {f.shape}")
    p0, p1, p2 = p[..., f[:, 0], :], p[..., f[:, 1], :], p[..., f[:, 2], :]
    return np.einsum("...ti,...ti->...", p0, np.cross(p1, p2)) / 6.0


def _tube(rings_x, segments, radius):
    """Closed tube: rings at ``rings_x`` (R,), ``segments`` around, one centre vertex per cap."""
    angle = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.zeros(segments), radius * np.cos(angle), radius * np.sin(angle)], 1)
    side = (ring[None] + np.stack([rings_x, 0 * rings_x, 0 * rings_x], 1)[:, None]).reshape(-1, 3)
    caps = np.array([[rings_x[0], 0, 0], [rings_x[-1], 0, 0]])
    points = np.concatenate([side, caps])
    r, s = np.meshgrid(np.arange(len(rings_x) - 1), np.arange(segments), indexing="ij")
    a = r * segments + s
    b = r * segments + (s + 1) % segments
    c = a + segments
    d = b + segments
    quads = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    first, last = len(side), len(side) + 1
    s = np.arange(segments)
    cap0 = np.stack([np.full(segments, first), (s + 1) % segments, s], 1)
    top = (len(rings_x) - 1) * segments
    cap1 = np.stack([np.full(segments, last), top + s, top + (s + 1) % segments], 1)
    return points, np.concatenate([quads, cap0, cap1]).astype(np.int32)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def two_bone_cylinder(*, rings=81, segments=48, radius=0.25, blend=0.5):
    """A tube from x = 0 to x = 2 with joints at x = 0 (root) and x = 1 (child), weights
    blending smoothly (smoothstep) from the first to the second joint over ``blend`` around x = 1."""
    xs = np.linspace(0.0, 2.0, rings)
    points, faces = _tube(xs, segments, radius)
    w1 = _smoothstep((points[:, 0] - (1 - blend / 2)) / blend)
    joints = xform.compose_trs([[0.0, 0, 0], [1.0, 0, 0]], [[0, 0, 0, 1.0]] * 2)
    skeleton = Skeleton(["root", "root/child"], [-1, 0], joints, joints)
    indices = np.tile(np.array([0, 1], np.int32), (len(points), 1))
    weights = np.stack([1 - w1, w1], 1).astype(np.float32)
    return SyntheticRig(points.astype(np.float32), faces, skeleton, indices, weights)


def child_rotation_xforms(rig, axis, angle):
    """Skinning transforms (J, 4, 4) of ``rig`` with its second joint rotated by ``angle``
    radians about ``axis`` (in its own frame): the twist (axis x) and bend (axis z) poses."""
    local = np.array(rig.skeleton.rest_transforms)
    spin = xform.compose_trs(np.zeros((1, 3)), quat.from_axis_angle(np.asarray([axis], float), [angle]))
    local[1] = local[1] @ spin[0]
    return rig.skeleton.skinning_transforms(rig.skeleton.world_transforms(local))


def joint_chain(*, joints=20, rings=730, segments=48, radius=0.3, length=10.0, influences=4, seed=0):
    """A long tube (rings × segments + 2 vertices; the defaults give 35,042) bound to a chain of
    ``joints`` evenly spaced joints; each vertex weights its ``influences`` nearest joints by a
    Gaussian of the distance along the tube (normalized), so every vertex has k non-zero weights
    except near the ends. Returns (rig, clip): a 2 s clip swinging every joint."""
    xs = np.linspace(0.0, length, rings)
    points, faces = _tube(xs, segments, radius)
    spacing = length / joints
    joint_x = spacing * np.arange(joints)
    dist = np.abs(points[:, 0, None] - joint_x[None, :])
    nearest = np.argsort(dist, axis=1, kind="stable")[:, :influences]
    w = np.exp(-(np.take_along_axis(dist, nearest, 1) / (0.5 * spacing)) ** 2)
    w[w < 1e-3] = 0
    w /= w.sum(1, keepdims=True)
    identity = np.tile([0, 0, 0, 1.0], (joints, 1))
    bind = xform.compose_trs(np.stack([joint_x, 0 * joint_x, 0 * joint_x], 1), identity)
    rest_x = np.where(np.arange(joints) == 0, 0.0, spacing)
    rest = xform.compose_trs(np.stack([rest_x, 0 * rest_x, 0 * rest_x], 1), identity)
    names = [f"j{j}" for j in range(joints)]
    skeleton = Skeleton(names, np.arange(joints) - 1, bind, rest)
    rng = np.random.default_rng(seed)
    keys = np.linspace(0.0, 2.0, 9)
    axes = rng.normal(size=(len(keys), joints, 3))
    angles = rng.uniform(-0.6, 0.6, size=(len(keys), joints))
    rotations = quat.from_axis_angle(axes, angles)
    translations = np.broadcast_to(rest[:, :3, 3], (len(keys), joints, 3))
    clip = Clip(keys, names, translations, rotations)
    rig = SyntheticRig(points.astype(np.float32), faces, skeleton, nearest.astype(np.int32), w.astype(np.float32))
    return rig, clip


def bent_bones_distance(points, angle):
    """Distance of each point to the two bones of ``two_bone_cylinder`` with the second joint
    bent by ``angle`` about z: segments (0,0,0)→(1,0,0) and (1,0,0)→(1,0,0) + (cos, sin, 0)."""
    p = np.asarray(points, dtype=np.float64)
    joint = np.array([1.0, 0, 0])
    tip = joint + np.array([np.cos(angle), np.sin(angle), 0])

    def segment(a, b):
        d = b - a
        t = np.clip((p - a) @ d / (d @ d), 0, 1)
        return np.linalg.norm(p - (a + t[:, None] * d), axis=1)

    return np.minimum(segment(np.zeros(3), joint), segment(joint, tip))
