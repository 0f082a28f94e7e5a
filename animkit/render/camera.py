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
                 up=(0.0, 1.0, 0.0), azimuth=0.0, margin=1.08):
    """(view, projection) of a perspective camera that sees the whole box [lo, hi], tightly.

    The eye looks at the box's centre from ``direction`` turned by ``azimuth`` radians about
    ``up``, at the smallest distance where all eight corners fit the field of view (shrunk by
    ``margin``); near and far hug the box so depth precision is spent on it.
    """
    centre, radius = bounding_sphere(lo, hi)
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    up = np.asarray(up, np.float64)
    d = np.asarray(direction, np.float64)
    if not np.linalg.norm(d) > 0:
        raise InputError(f"direction: expected a non-zero vector, got {direction!r}")
    if not (width > 0 and height > 0):
        raise InputError(f"width, height: expected positive sizes, got {width} x {height}")
    # Rodrigues rotation of the view direction about the up axis.
    k = up / np.linalg.norm(up)
    c, s = math.cos(azimuth), math.sin(azimuth)
    d = d * c + np.cross(k, d) * s + k * (k @ d) * (1 - c)
    d = d / np.linalg.norm(d)
    rot = projection.look_at(centre + d, centre, up)[:3, :3]  # rows: right, up, towards the eye
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    q = (corners - centre) @ rot.T
    tan_y = math.tan(fovy / 2) / margin
    tan_x = tan_y * width / height
    # A corner at (x, y, z) seen from distance D (z towards the eye) fits when
    # |x| ≤ (D − z) tan_x and |y| ≤ (D − z) tan_y.
    distance = float(np.max(q[:, 2] + np.maximum(np.abs(q[:, 0]) / tan_x, np.abs(q[:, 1]) / tan_y)))
    distance = max(distance, 1e-6 * radius, float(q[:, 2].max()) + 1e-3 * radius)
    view = projection.look_at(centre + d * distance, centre, up)
    nearest, farthest = distance - q[:, 2].max(), distance - q[:, 2].min()
    near = max(0.9 * nearest, 1e-3 * farthest)
    proj = projection.perspective(fovy, width / height, near, 1.1 * farthest)
    return view, proj


def turntable(lo, hi, width, height, count, **kwargs):
    """``count`` cameras (view, projection) circling the box about the up axis."""
    count = int(count)
    if count < 1:
        raise InputError(f"turntable: expected at least one view, got {count}")
    return [frame_bounds(lo, hi, width, height, azimuth=2 * math.pi * i / count, **kwargs)
            for i in range(count)]
