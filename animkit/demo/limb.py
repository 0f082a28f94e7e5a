"""The demo's arm, made in code: a closed surface of revolution, its skin weights and a bulge.

The arm lies along +x with y up: shoulder joint at x = 0, elbow at ``ELBOW_X``, wrist at
``WRIST_X``, a flat hand beyond it with a thumb bump on its +y side (so that a twist of the hand
is visible in a picture). The surface is rings of ``segments`` vertices around the x axis closed
by a pole at each end: every edge is shared by exactly two triangles, so the volume enclosed is
well defined (divergence theorem) and can be compared before and after skinning.
"""

import dataclasses

import numpy as np

from animkit.errors import InputError
from animkit.math.mesh import vertex_normals

ELBOW_X = 1.6
WRIST_X = 3.1
HAND_END_X = 3.9

# Radius along the arm: (x, radius) control points joined by smoothsteps (C1, no overshoot).
_PROFILE = np.array([
    (0.0, 0.34), (0.8, 0.33), (ELBOW_X, 0.25), (2.15, 0.27),
    (WRIST_X, 0.18), (3.45, 0.21), (HAND_END_X, 0.19),
])
# Half-widths of the regions where two bones share a vertex, around the elbow and the wrist.
ELBOW_BLEND = 0.3
WRIST_BLEND = 0.35


@dataclasses.dataclass(frozen=True)
class LimbMesh:
    """The arm at rest: positions, faces, per-vertex axial position and angle around the axis."""

    points: np.ndarray   # (V, 3) float32
    faces: np.ndarray    # (T, 3) int32, counter-clockwise seen from outside
    axial: np.ndarray    # (V,) float64, x of the vertex on the straight arm
    around: np.ndarray   # (V,) float64, angle from +y towards +z, radians


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _profile_radius(x):
    """Radius of the round arm at axial positions x (held constant beyond the end points)."""
    xs, rs = _PROFILE[:, 0], _PROFILE[:, 1]
    i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, len(xs) - 2)
    t = smoothstep((x - xs[i]) / (xs[i + 1] - xs[i]))
    return rs[i] + (rs[i + 1] - rs[i]) * t


def _cross_section(x, theta):
    """(y, z) of the surface at axial x and angle theta: round arm, flat hand, thumb bump."""
    base = _profile_radius(x)
    into_hand = smoothstep((x - WRIST_X) / 0.35)
    # The hand widens in y and flattens in z.
    ry = base * (1.0 + 0.3 * into_hand)
    rz = base * (1.0 - 0.4 * into_hand)
    thumb = 0.09 * np.exp(-((x - 3.45) / 0.14) ** 2) * np.exp(-(np.angle(np.exp(1j * theta)) / 0.5) ** 2)
    return (ry + thumb) * np.cos(theta), rz * np.sin(theta)


def limb_mesh(*, segments=72, ring_spacing=0.04, cap_rings=8):
    """Build the closed arm surface. ``segments`` vertices per ring; rings every ``ring_spacing``."""
    if segments < 3 or cap_rings < 1 or not (0 < ring_spacing <= 0.5):
        raise InputError(
            f"limb_mesh: expected segments >= 3, cap_rings >= 1 and 0 < ring_spacing <= 0.5, "
            f"got {segments}, {cap_rings}, {ring_spacing}"
        )
    shoulder_cap = _profile_radius(0.0) * 0.9
    hand_cap = 0.22
    # Caps are quarter ellipses: x = x0 -/+ c cos(phi), radius scaled by sin(phi).
    phi = np.linspace(0.0, 0.5 * np.pi, cap_rings + 1)[1:]
    body = np.linspace(0.0, HAND_END_X, int(round(HAND_END_X / ring_spacing)) + 1)[1:-1]
    ring_x = np.concatenate([-shoulder_cap * np.cos(phi), body, HAND_END_X + hand_cap * np.cos(phi[::-1])])
    ring_scale = np.concatenate([np.sin(phi), np.ones_like(body), np.sin(phi[::-1])])
    # Cap rings take the cross-section of the end they close.
    section_x = np.clip(ring_x, 0.0, HAND_END_X)

    theta = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    rings = len(ring_x)
    sx = np.repeat(section_x, segments).reshape(rings, segments)
    th = np.broadcast_to(theta, (rings, segments))
    y, z = _cross_section(sx, th)
    ring_points = np.stack(
        [np.broadcast_to(ring_x[:, None], (rings, segments)), y * ring_scale[:, None], z * ring_scale[:, None]],
        axis=-1,
    ).reshape(-1, 3)
    poles = np.array([[-shoulder_cap, 0.0, 0.0], [HAND_END_X + hand_cap, 0.0, 0.0]])
    points = np.concatenate([ring_points, poles])
    first_pole, last_pole = rings * segments, rings * segments + 1

    # Quads between consecutive rings, split in two; (theta, x) order makes them face outwards.
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    a = i * segments + j
    b = i * segments + (j + 1) % segments
    c = (i + 1) * segments + j
    d = (i + 1) * segments + (j + 1) % segments
    quads = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    ring0 = np.arange(segments)
    ring_last = (rings - 1) * segments + np.arange(segments)
    fan0 = np.stack([np.full(segments, first_pole), (ring0 + 1) % segments, ring0], -1)
    fan1 = np.stack([np.full(segments, last_pole), ring_last, (rings - 1) * segments + (ring0 + 1) % segments], -1)
    faces = np.concatenate([quads, fan0, fan1]).astype(np.int32)

    axial = np.concatenate([np.repeat(section_x, segments), [0.0, HAND_END_X]])
    around = np.concatenate([np.tile(theta, rings), [0.0, 0.0]])
    return LimbMesh(points=points.astype(np.float32), faces=faces, axial=axial, around=around)


def skin_weights(axial):
    """Influences ``(indices (V, 2) int32, weights (V, 2) float32)`` over joints 0, 1, 2.

    Each bone owns the vertices along it; across a joint the weight passes smoothly from the
    parent bone to the child over ``2 * *_BLEND`` of arm length. At most two bones share a vertex
    (the two blend regions do not overlap).
    """
    to_forearm = smoothstep((axial - (ELBOW_X - ELBOW_BLEND)) / (2 * ELBOW_BLEND))
    to_hand = smoothstep((axial - (WRIST_X - WRIST_BLEND)) / (2 * WRIST_BLEND))
    near_elbow = axial < 0.5 * (ELBOW_X + WRIST_X)
    indices = np.where(near_elbow[:, None], [0, 1], [1, 2]).astype(np.int32)
    weights = np.where(
        near_elbow[:, None],
        np.stack([1.0 - to_forearm, to_forearm], -1),
        np.stack([1.0 - to_hand, to_hand], -1),
    )
    return indices, weights.astype(np.float32)


def biceps_bulge(mesh, *, height=0.08, center=0.75, length=0.35):
    """Offsets ``(V, 3)`` float32 of a muscle bulge on the inner (+y) side of the upper arm.

    Along the rest surface's normals, Gaussian along the arm, fading to nothing around the back.
    """
    normals = vertex_normals(mesh.points.astype(np.float64), mesh.faces)
    along = np.exp(-((mesh.axial - center) / length) ** 2)
    inner = np.maximum(np.cos(mesh.around), 0.0) ** 2
    amount = height * along * inner
    amount[mesh.axial <= 0.0] = 0.0  # the shoulder cap stays put
    return (normals * amount[:, None]).astype(np.float32)
