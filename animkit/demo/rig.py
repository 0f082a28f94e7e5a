"""The built-in demo rig: a three-joint arm whose clip bends the elbow and twists the wrist.

Everything is generated in code (no data file): the closed arm surface of ``limb.py``, a
shoulder → elbow → wrist skeleton, smooth two-bone skin weights, a biceps bulge blend shape
driven by the bend, and a two-second clip — the elbow bends to ``BEND_DEG``, then the hand
twists by ``TWIST_DEG`` about the forearm. A 180° twist is the case where linear blend skinning
collapses the wrist to a line ("candy wrapper"): halfway between a rotation by 0 and one by 180°
the average of the two matrices maps every point onto the axis.

Units: 1 = 10 cm (``meters_per_unit`` 0.1), so the arm is about 44 cm long.
"""

import numpy as np

from animkit.anim.blendshapes import BlendShape
from animkit.anim.clip import Clip
from animkit.anim.influences import Influences
from animkit.anim.skeleton import Skeleton
from animkit.demo import limb
from animkit.math import quat, xform
from animkit.scene import Mesh, Rig, Scene, Skin, TransformTrack

JOINTS = ("shoulder", "elbow", "wrist")
PARENTS = (-1, 0, 1)
BEND_DEG = 120.0
TWIST_DEG = 180.0
FPS = 24
FRAMES = 48
# The clip in frames: the elbow bends over [0, 20], then the hand twists over [20, 42] and holds.
_BEND_SPAN = (0, 20)
_TWIST_SPAN = (20, 42)
_KEY_EVERY = 2  # frames between keys; slerp between keys 2 frames apart is smooth enough


def _ease(frames, span):
    """0 → 1 over ``span`` (frames), smooth at both ends, held outside."""
    start, end = span
    return limb.smoothstep((np.asarray(frames, dtype=np.float64) - start) / (end - start))


def demo_clip():
    """Keys every ``_KEY_EVERY`` frames: elbow about +z (bending towards +y), wrist about its
    own x axis (the forearm), bulge weight = bend / BEND_DEG."""
    key_frames = np.arange(0, FRAMES, _KEY_EVERY, dtype=np.float64)
    if key_frames[-1] != FRAMES - 1:
        key_frames = np.append(key_frames, FRAMES - 1)
    bend = np.radians(BEND_DEG) * _ease(key_frames, _BEND_SPAN)
    twist = np.radians(TWIST_DEG) * _ease(key_frames, _TWIST_SPAN)
    keys = key_frames.shape[0]
    rotations = np.zeros((keys, len(JOINTS), 4))
    rotations[:, 0] = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.zeros(keys))
    rotations[:, 1] = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), bend)
    rotations[:, 2] = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), twist)
    translations = np.broadcast_to(_joint_offsets(), (keys, len(JOINTS), 3))
    return Clip(
        times=key_frames / FPS,
        joint_names=JOINTS,
        translations=translations,
        rotations=rotations,
        blend_shape_names=("biceps",),
        blend_shape_weights=(bend / np.radians(BEND_DEG))[:, None],
    )


def _joint_offsets():
    """Each joint's translation from its parent along the straight arm."""
    return np.array([[0.0, 0.0, 0.0], [limb.ELBOW_X, 0.0, 0.0], [limb.WRIST_X - limb.ELBOW_X, 0.0, 0.0]])


def demo_skeleton():
    local = xform.compose_trs(_joint_offsets(), np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(JOINTS), 4)))
    world = np.cumsum(_joint_offsets(), axis=0)
    bind = xform.compose_trs(world, np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(JOINTS), 4)))
    return Skeleton(names=JOINTS, parents=np.array(PARENTS), bind_transforms=bind, rest_transforms=local)


def demo_scene(*, segments=72, ring_spacing=0.04):
    """The demo arm as a Scene: one skinned Mesh (about 8,000 vertices with the defaults) bound
    to one Rig, so that it is evaluated by the same path as an imported USD character
    (``animkit.scene.evaluate``: blend shapes, then skinning)."""
    surface = limb.limb_mesh(segments=segments, ring_spacing=ring_spacing)
    indices, weights = limb.skin_weights(surface.axial)
    faces = surface.faces
    triangles = faces.shape[0]
    arm = Mesh(
        path="/DemoArm/Arm",
        points=surface.points,
        faces=faces,
        triangle_face=np.arange(triangles, dtype=np.int32),
        corners=np.arange(3 * triangles, dtype=np.int32).reshape(triangles, 3),
        corner_points=faces.reshape(-1),
        local_to_world=TransformTrack.constant(),
        rig=0,
        skin=Skin(influences=Influences(indices, weights), geom_bind=np.eye(4), method="lbs"),
        blend_shapes=(BlendShape(name="biceps", offsets=limb.biceps_bulge(surface)),),
    )
    rig = Rig(path="/DemoArm/Skeleton", skeleton=demo_skeleton(), clip=demo_clip(),
              local_to_world=TransformTrack.constant())
    return Scene(
        meshes=(arm,), rigs=(rig,), start_time=0.0, end_time=(FRAMES - 1) / FPS,
        frames_per_second=float(FPS), meters_per_unit=0.1, path="animkit demo arm",
    )


def twist_angles(clip, times):
    """Twist of the wrist (radians, in [0, π]) at ``times``: the angle of its local rotation."""
    sample = clip.sample(times)
    wrist = sample.joint_names.index("wrist")
    _, angle = quat.to_axis_angle(sample.rotations[:, wrist])
    return np.abs(np.asarray(angle, dtype=np.float64))
