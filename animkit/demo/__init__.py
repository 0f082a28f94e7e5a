"""`animkit demo`: a built-in arm rig skinned three ways, cached, measured and pictured.

``demo_scene()`` builds the rig (no data files); ``run_demo(out_dir, progress=...)`` runs the
whole pipeline and returns the figures (``demo_units(frames)`` progress units in all).
"""

from animkit.demo.pipeline import METHODS, DemoResult, MethodResult, demo_units, run_demo
from animkit.demo.rig import demo_scene

__all__ = ["METHODS", "DemoResult", "MethodResult", "demo_scene", "demo_units", "run_demo"]
