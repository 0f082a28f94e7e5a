"""NumPy shading rasterizer that matches OpenGL (RTR4 chapter 5): ``render`` a mesh with the
book's lights (:mod:`animkit.render.lights`) and shading models (:class:`Material`)."""

from . import lights
from .lights import CapsuleLight, DirectionalLight, InverseSquare, PointLight, Smooth, SpotLight
from .pipeline import RenderResult, render
from .shading import Material

__all__ = [
    "render", "RenderResult", "Material", "lights", "DirectionalLight", "PointLight", "SpotLight",
    "CapsuleLight", "InverseSquare", "Smooth",
]
