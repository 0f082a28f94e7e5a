"""Preview renders of a vertex sequence: a camera framing every frame, a default light rig,
optionally a turntable — what ``animkit render`` draws."""

import math

import numpy as np

from animkit.errors import InputError
from animkit.math import mesh

from . import camera
from .lights import DirectionalLight, three_point_rig
from .pipeline import render
from .shading import Material

LIGHT_RIGS = ("default", "key", "headlight")
BACKGROUND = (0.18, 0.18, 0.2)


def _rig(kind, centre, radius, view):
    if kind == "headlight":
        forward = -np.linalg.inv(view)[:3, 2]  # the camera looks down its −z
        return [DirectionalLight(forward, (1.0, 1.0, 1.0))]
    rig = three_point_rig(centre, radius)
    return rig[:1] if kind == "key" else rig


def render_preview(positions, faces, *, width=512, height=512, shading="pixel", model="gooch",
                   lights="default", turntable=0, surface_color=(0.8, 0.55, 0.35), background=BACKGROUND,
                   threads=None, progress=None):
    """Colour images (list of (H, W, 3) float32) of ``positions`` (F, V, 3) or (V, 3).

    One camera frames the bounding box of all frames. ``turntable`` N > 0 circles the camera
    about the up axis: a single frame becomes N views; a sequence turns once every N frames.
    ``threads``: as :func:`animkit.render.render` (bands of rows in parallel; same images for
    any count). ``progress`` is called with 1 per image rendered.
    """
    p = np.asarray(positions, dtype=np.float32)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[-1] != 3:
        raise InputError(f"positions: expected (F, V, 3) or (V, 3), got shape {p.shape}")
    if lights not in LIGHT_RIGS:
        raise InputError(f"lights: expected one of {LIGHT_RIGS}, got {lights!r}")
    turntable = int(turntable)
    if turntable < 0:
        raise InputError(f"turntable: expected a number of views ≥ 0, got {turntable}")
    lo, hi = mesh.bounding_box(p)
    centre, radius = camera.bounding_sphere(lo, hi)
    material = Material(model, surface_color)
    count = turntable if (turntable and p.shape[0] == 1) else p.shape[0]
    images = []
    for i in range(count):
        frame = p[0] if p.shape[0] == 1 else p[i]
        azimuth = 2 * math.pi * i / turntable if turntable else 0.0
        view, proj = camera.frame_bounds(lo, hi, width, height, azimuth=azimuth)
        result = render(frame, faces, view=view, projection=proj, lights=_rig(lights, centre, radius, view),
                        material=material, width=width, height=height, shading=shading, background=background,
                        threads=threads)
        images.append(result.color)
        if progress is not None:
            progress(1)
    return images
