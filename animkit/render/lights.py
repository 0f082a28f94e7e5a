"""Light sources of RTR4 §5.2: directional, point, spot and capsule lights, and distance falloffs.

Every light answers two questions for a batch of surface points ``p`` given as ``(3, n)`` rows
(x, y, z — structure of arrays, which NumPy evaluates far faster than ``(n, 3)``):

- ``evaluate(p) -> (l, c_light)``: the unit direction towards the light and the light colour
  reaching each point, both ``(3, n)``;
- ``reaches(center, radius) -> bool``: whether any point of that bounding sphere can receive
  light, so that a light whose range cannot touch a mesh is culled before any shading.

Colours are linear RGB; positions and directions are world space.
"""

import dataclasses
import math

import numpy as np

from animkit.errors import InputError


def _vec3(name, value):
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise InputError(f"{name}: expected three finite numbers, got {value!r}")
    return v


def _unit(name, value):
    v = _vec3(name, value)
    n = np.linalg.norm(v)
    if n == 0:
        raise InputError(f"{name}: expected a non-zero direction, got {value!r}")
    return v / n


def _positive(name, value, *, allow_none=False):
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a positive number, got {value!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise InputError(f"{name}: expected a positive finite number, got {value!r}")
    return v


# ---------------------------------------------------------------------------------------------
# Distance falloffs f_dist(r)


@dataclasses.dataclass(frozen=True)
class InverseSquare:
    """Inverse-square attenuation (r0 / r)² (eq. 5.11), with the singularity at r = 0 tamed by
    ``epsilon`` (r0² / (r² + ε), eq. 5.12) and/or by clamping r at ``r_min`` (eq. 5.13; both
    together give r0² / (max(r, r_min)² + ε)), and windowed to reach zero at ``r_max`` by
    f_win = (1 − (r / r_max)⁴)⁺² (eq. 5.14, which reads the true r)."""

    r0: float = 1.0
    epsilon: float | None = None
    r_min: float | None = None
    r_max: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "r0", _positive("r0", self.r0))
        object.__setattr__(self, "epsilon", _positive("epsilon", self.epsilon, allow_none=True))
        object.__setattr__(self, "r_min", _positive("r_min", self.r_min, allow_none=True))
        object.__setattr__(self, "r_max", _positive("r_max", self.r_max, allow_none=True))

    @property
    def range(self):
        return math.inf if self.r_max is None else self.r_max

    def __call__(self, r2):
        """f_dist from the squared distance r² (no square root needed)."""
        r0_sq = self.r0 * self.r0
        clamped = r2 if self.r_min is None else np.maximum(r2, self.r_min * self.r_min)
        f = r0_sq / (clamped if self.epsilon is None else clamped + self.epsilon)
        if self.r_max is not None:
            x2 = r2 / (self.r_max * self.r_max)
            win = np.maximum(1.0 - x2 * x2, 0.0)
            f = f * (win * win)
        return f


@dataclasses.dataclass(frozen=True)
class Smooth:
    """The cheap smooth falloff of Just Cause 2, f_dist = (1 − (r / r_max)²)⁺² (eq. 5.16)."""

    r_max: float

    def __post_init__(self):
        object.__setattr__(self, "r_max", _positive("r_max", self.r_max))

    @property
    def range(self):
        return self.r_max

    def __call__(self, r2):
        f = np.maximum(1.0 - r2 / (self.r_max * self.r_max), 0.0)
        return f * f


def _vectors(obj, *names):
    """Validate and store the named 3-vector fields of a frozen light as float64 arrays."""
    for name in names:
        object.__setattr__(obj, name, _vec3(name, getattr(obj, name)))


def _check_falloff(falloff):
    if not callable(falloff) or not hasattr(falloff, "range"):
        raise InputError(f"falloff: expected InverseSquare(...) or Smooth(...), got {falloff!r}")
    return falloff


def _sphere_distance(center, radius, point):
    return max(float(np.linalg.norm(np.asarray(center) - point)) - radius, 0.0)


def _towards(position, p):
    """d = p_light − p, r² and l = d / r (eq. 5.10) for (3, n) points."""
    d = position.astype(p.dtype)[:, None] - p
    r2 = d[0] * d[0]
    r2 += d[1] * d[1]
    r2 += d[2] * d[2]
    inv_r = 1.0 / np.sqrt(r2)
    d *= inv_r  # in place: l = d / r
    return d, r2


# ---------------------------------------------------------------------------------------------
# Lights


@dataclasses.dataclass(frozen=True)
class DirectionalLight:
    """Light arriving from one direction everywhere; ``direction`` is the way the light travels,
    so the light vector is l = −direction (normalized)."""

    direction: tuple
    color: tuple

    def __post_init__(self):
        object.__setattr__(self, "direction", _unit("direction", self.direction))
        _vectors(self, "color")

    def reaches(self, center, radius):
        return True

    def evaluate(self, p):
        n = p.shape[1]
        l = np.broadcast_to((-self.direction).astype(p.dtype)[:, None], (3, n))
        c = np.broadcast_to(self.color.astype(p.dtype)[:, None], (3, n))
        return l, c


@dataclasses.dataclass(frozen=True)
class PointLight:
    """A punctual light at ``position``: c_light = color · f_dist(r) (eq. 5.15)."""

    position: tuple
    color: tuple
    falloff: object = InverseSquare()

    def __post_init__(self):
        _vectors(self, "position", "color")
        _check_falloff(self.falloff)

    def reaches(self, center, radius):
        return _sphere_distance(center, radius, self.position) < self.falloff.range

    def evaluate(self, p):
        l, r2 = _towards(self.position, p)
        return l, self.color.astype(p.dtype)[:, None] * self.falloff(r2)


@dataclasses.dataclass(frozen=True)
class SpotLight:
    """A point light limited to a cone around ``direction`` (eqs. 5.17–5.18): full intensity
    inside the penumbra angle, none beyond the umbra angle, and in between t² ("frostbite") or
    smoothstep(t) ("threejs") of t = ((cos θs − cos θu) / (cos θp − cos θu)) clamped to [0, 1]."""

    position: tuple
    direction: tuple
    color: tuple
    umbra_deg: float
    penumbra_deg: float
    falloff: object = InverseSquare()
    profile: str = "frostbite"

    def __post_init__(self):
        _vectors(self, "position", "color")
        object.__setattr__(self, "direction", _unit("direction", self.direction))
        _check_falloff(self.falloff)
        umbra, penumbra = float(self.umbra_deg), float(self.penumbra_deg)
        if not (0 < umbra < 180):
            raise InputError(f"umbra_deg: expected an angle in (0, 180) degrees, got {self.umbra_deg!r}")
        if not (0 <= penumbra < umbra):
            raise InputError(
                f"penumbra_deg: expected an angle in [0, umbra_deg = {umbra}) degrees, got {self.penumbra_deg!r}")
        if self.profile not in ("frostbite", "threejs"):
            raise InputError(f"profile: expected 'frostbite' or 'threejs', got {self.profile!r}")
        object.__setattr__(self, "umbra_deg", umbra)
        object.__setattr__(self, "penumbra_deg", penumbra)

    def directional(self, cos_s):
        """f_dir from cos θs, the cosine between the spot direction and −l (eq. 5.18)."""
        cos_u = math.cos(math.radians(self.umbra_deg))
        cos_p = math.cos(math.radians(self.penumbra_deg))
        t = np.clip((cos_s - cos_u) / (cos_p - cos_u), 0.0, 1.0)
        if self.profile == "frostbite":
            return t * t
        return t * t * (3.0 - 2.0 * t)

    def reaches(self, center, radius):
        if _sphere_distance(center, radius, self.position) >= self.falloff.range:
            return False
        # Cone–sphere test: the sphere is lit only if some point lies within the umbra angle.
        to_center = np.asarray(center) - self.position
        dist = float(np.linalg.norm(to_center))
        if dist <= radius:
            return True
        angle = math.acos(max(-1.0, min(1.0, float(to_center @ self.direction) / dist)))
        return angle - math.asin(min(1.0, radius / dist)) < math.radians(self.umbra_deg)

    def evaluate(self, p):
        l, r2 = _towards(self.position, p)
        s = self.direction.astype(p.dtype)
        cos_s = -(s[0] * l[0] + s[1] * l[1] + s[2] * l[2])
        return l, self.color.astype(p.dtype)[:, None] * (self.falloff(r2) * self.directional(cos_s))


@dataclasses.dataclass(frozen=True)
class CapsuleLight:
    """A line-segment light from ``a`` to ``b`` (§5.2.3): each point is lit from the closest
    point on the segment, as a point light there."""

    a: tuple
    b: tuple
    color: tuple
    falloff: object = InverseSquare()

    def __post_init__(self):
        _vectors(self, "a", "b", "color")
        _check_falloff(self.falloff)

    def closest(self, p):
        """Closest point of the segment to each of the (3, n) points."""
        ab = (self.b - self.a).astype(p.dtype)
        a = self.a.astype(p.dtype)[:, None]
        length2 = float(ab @ ab)
        if length2 == 0:  # a degenerate capsule is a point light
            return np.broadcast_to(a, p.shape)
        t = ((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1] + (p[2] - a[2]) * ab[2]) / length2
        t = np.clip(t, 0.0, 1.0)
        return a + ab[:, None] * t

    def reaches(self, center, radius):
        c = np.asarray(center, dtype=np.float64)[:, None]
        q = self.closest(c)[:, 0]
        return _sphere_distance(center, radius, q) < self.falloff.range

    def evaluate(self, p):
        d = self.closest(p) - p
        r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        l = d / np.sqrt(r2)
        return l, self.color.astype(p.dtype)[:, None] * self.falloff(r2)


LIGHT_TYPES = (DirectionalLight, PointLight, SpotLight, CapsuleLight)


def check_lights(lights):
    """The lights as a list (one light or None are accepted too); InputError for anything else."""
    if lights is None:
        return []
    if isinstance(lights, LIGHT_TYPES):
        return [lights]
    try:
        lights = list(lights)
    except TypeError:
        raise InputError(f"lights: expected a list of lights, got {type(lights).__name__}") from None
    for i, light in enumerate(lights):
        if not isinstance(light, LIGHT_TYPES):
            raise InputError(f"lights[{i}]: expected a DirectionalLight, PointLight, SpotLight or "
                             f"CapsuleLight, got {type(light).__name__}")
    return lights


def three_point_rig(center, radius):
    """A key, fill and rim light around a bounding sphere, scaled to it (the CLI's default).

    Colours follow the reference scene's key/fill/back rig; distances and falloff windows grow
    with the radius so that any mesh is lit alike.
    """
    center = _vec3("center", center)
    radius = _positive("radius", radius)
    s = radius / 1.2  # the reference rig was set up around a sphere of radius ≈ 1.2
    rig = [
        ((3.0, 4.0, 3.0), (40.0, 38.0, 34.0), 12.0),
        ((-3.5, 1.0, 2.0), (6.0, 8.0, 14.0), 10.0),
        ((0.5, 2.5, -3.0), (12.0, 9.0, 5.0), 8.0),
    ]
    return [
        PointLight(center + s * np.asarray(pos), np.asarray(col),
                   InverseSquare(r0=s, epsilon=s * s, r_max=s * r_max))
        for pos, col, r_max in rig
    ]
