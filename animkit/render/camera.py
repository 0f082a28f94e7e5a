"""Cameras that frame a bounding box: the default view of ``animkit render`` and turntables."""

import math

import numpy as np

from animkit.errors import InputError
from animkit.math import projection

#: default view direction (from the target towards the eye): front, a little right and above.
DEFAULT_DIRECTION = (0.45, 0.3, 1.0)


def bounding_sphere(lo, hi):
    """(centre, radius) of the sphere around an axis-aligned box."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise InputError("bounds: expected finite (3,) lo and hi corners")
    return (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-9)


def frame_bounds(lo, hi, width, height, *, fovy=math.radians(35.0), direction=DEFAULT_DIRECTION,
                 up=(0.0, 1.0, 0.0), azimuth=0.0, margin=1.05):
    """(view, projection) of a perspective camera that sees the whole box [lo, hi].

    The eye looks at the box's centre from ``direction`` turned by ``azimuth`` radians about
    ``up``, far enough that the bounding sphere fits both the vertical and the horizontal field
    of view (times ``margin``); near and far hug the sphere so depth precision is spent on it.
    """
    centre, radius = bounding_sphere(lo, hi)
    up = np.asarray(up, np.float64)
    d = np.asarray(direction, np.float64)
    if not np.linalg.norm(d) > 0:
        raise InputError(f"direction: expected a non-zero vector, got {direction!r}")
    # Rodrigues rotation of the view direction about the up axis.
    k = up / np.linalg.norm(up)
    c, s = math.cos(azimuth), math.sin(azimuth)
    d = d * c + np.cross(k, d) * s + k * (k @ d) * (1 - c)
    d = d / np.linalg.norm(d)
    aspect = width / height
    half = min(fovy / 2, math.atan(math.tan(fovy / 2) * aspect))
    distance = margin * radius / math.sin(half)
    eye = centre + d * distance
    view = projection.look_at(eye, centre, up)
    near = max(distance - 1.5 * radius, distance * 1e-3)
    proj = projection.perspective(fovy, aspect, near, distance + 1.5 * radius)
    return view, proj


def turntable(lo, hi, width, height, count, **kwargs):
    """``count`` cameras (view, projection) circling the box about the up axis."""
    count = int(count)
    if count < 1:
        raise InputError(f"turntable: expected at least one view, got {count}")
    return [frame_bounds(lo, hi, width, height, azimuth=2 * math.pi * i / count, **kwargs)
            for i in range(count)]
