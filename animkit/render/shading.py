"""Shading models as templates with parameters (RTR4 §5.3.3), evaluated in the multi-light form
of eq. 5.6:

    c_shaded = f_unlit(n, v) + Σᵢ (lᵢ · n)⁺ c_lightᵢ f_lit(lᵢ, n, v)

A :class:`Material` names a model and carries its parameters; the model turns them into
per-draw constants once (§5.3.1: what is constant over a draw call is computed once), and says
which inputs it reads, so the evaluator computes only those: Lambert never builds the view
vector or a highlight, and a model whose f_lit is a constant colour has it factored out of the
light sum. Adding a model is one subclass of :class:`ShadingModel` registered in ``MODELS``.

Vectors are ``(3, n)`` rows (structure of arrays) in world space, float32 like a shader.
"""

import dataclasses
import types

import numpy as np

from animkit.errors import InputError


class ShadingModel:
    """The interface a shading model plugs into.

    ``defaults``: its parameters and their default values; ``reads_view``: whether f_unlit or
    f_lit use the view vector v; ``constant_lit``: whether f_lit is one colour (then the light
    sum is accumulated first and multiplied once).
    """

    name = ""
    defaults: dict = {}
    reads_view = False
    constant_lit = False

    def constants(self, surface_color, params):
        """Per-draw constants from the material (computed once, not per pixel)."""
        raise NotImplementedError

    def unlit(self, k, n, v):
        """f_unlit: a (3, 1) or (3, n) colour (or None when the model has no unlit term)."""
        return None

    def lit(self, k, l, n, v, n_dot_l):
        """f_lit for one light: (3, n), or a (3, 1) colour when ``constant_lit``."""
        raise NotImplementedError


class Lambert(ShadingModel):
    """Lambert: f_lit = c_surface (eq. 5.7), no unlit term, so c = Σ (l·n)⁺ c_light c_surface
    (eq. 5.8)."""

    name = "lambert"
    defaults = {}
    constant_lit = True

    def constants(self, surface_color, params):
        return types.SimpleNamespace(surface=surface_color[:, None])

    def lit(self, k, l, n, v, n_dot_l):
        return k.surface


class Gooch(ShadingModel):
    """Gooch shading with a highlight in its multi-light form (eqs. 5.19–5.21):
    f_unlit = ½ c_cool, f_lit = s c_highlight + (1 − s) c_warm with
    c_cool = cool + ¼ c_surface, c_warm = warm + ¼ c_surface, r = 2 (n·l) n − l and
    s = (100 (r·v) − 97) clamped to [0, 1]. c_highlight defaults to (2, 2, 2) as eq. 5.20
    (eq. 5.2's single-light form uses (1, 1, 1))."""

    name = "gooch"
    defaults = {
        "cool": (0.0, 0.0, 0.55),
        "warm": (0.3, 0.3, 0.0),
        "surface_weight": 0.25,
        "highlight": (2.0, 2.0, 2.0),
        "highlight_scale": 100.0,
        "highlight_bias": 97.0,
    }
    reads_view = True

    def constants(self, surface_color, params):
        w = np.float32(params["surface_weight"])
        cool = np.asarray(params["cool"], np.float32) + w * surface_color
        warm = np.asarray(params["warm"], np.float32) + w * surface_color
        high = np.asarray(params["highlight"], np.float32)
        return types.SimpleNamespace(
            half_cool=(0.5 * cool)[:, None], warm=warm[:, None], high_minus_warm=(high - warm)[:, None],
            scale=np.float32(params["highlight_scale"]), bias=np.float32(params["highlight_bias"]),
        )

    def unlit(self, k, n, v):
        return k.half_cool

    def lit(self, k, l, n, v, n_dot_l):
        # r · v = 2 (n·l)(n·v) − l·v, without building r.
        r_dot_v = 2.0 * n_dot_l * v.n_dot_v - (l[0] * v.v[0] + l[1] * v.v[1] + l[2] * v.v[2])
        s = np.clip(k.scale * r_dot_v - k.bias, 0.0, 1.0)
        lit = s * k.high_minus_warm
        lit += k.warm
        return lit


MODELS = {m.name: m for m in (Gooch(), Lambert())}


@dataclasses.dataclass(frozen=True)
class Material:
    """A shading model and its parameters: ``Material("gooch", surface_color=(r, g, b))``;
    model-specific parameters (see each model's ``defaults``) go in ``params``."""

    model: str = "gooch"
    surface_color: tuple = (0.8, 0.55, 0.35)
    params: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.model not in MODELS:
            raise InputError(f"material.model: expected one of {sorted(MODELS)}, got {self.model!r}")
        c = np.asarray(self.surface_color, dtype=np.float64)
        if c.shape != (3,) or not np.isfinite(c).all():
            raise InputError(f"material.surface_color: expected three finite numbers, got {self.surface_color!r}")
        unknown = set(self.params) - set(MODELS[self.model].defaults)
        if unknown:
            raise InputError(f"material.params: {sorted(unknown)} are not parameters of "
                             f"{self.model!r} (it has {sorted(MODELS[self.model].defaults)})")

    def compile(self):
        """(model, per-draw constants) for the evaluator."""
        model = MODELS[self.model]
        params = {**model.defaults, **self.params}
        return model, model.constants(np.asarray(self.surface_color, np.float32), params)


def shade(p, n, eye, lights, material):
    """Colours ``(3, m)`` float32 at points ``p`` with unit normals ``n`` (both ``(3, m)``)."""
    model, k = material.compile()
    m = p.shape[1]
    view = None
    if model.reads_view:
        v = eye.astype(np.float32)[:, None] - p
        v = v / np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        view = types.SimpleNamespace(v=v, n_dot_v=n[0] * v[0] + n[1] * v[1] + n[2] * v[2])
    out = np.zeros((3, m), dtype=np.float32)
    unlit = model.unlit(k, n, view)
    if unlit is not None:
        out += unlit
    summed = np.zeros((3, m), dtype=np.float32) if model.constant_lit else out
    for light in lights:
        l, c_light = light.evaluate(p)
        n_dot_l = l[0] * n[0]
        n_dot_l += l[1] * n[1]
        n_dot_l += l[2] * n[2]
        weight = c_light * np.clip(n_dot_l, 0.0, 1.0)
        if model.constant_lit:
            summed += weight
        else:
            lit = np.broadcast_to(model.lit(k, l, n, view, n_dot_l), weight.shape)
            summed += np.multiply(weight, lit, out=weight)  # weight is this light's own array
    if model.constant_lit and lights:
        out += summed * model.lit(k, None, n, view, None)
    return out
