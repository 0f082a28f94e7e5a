"""`animkit demo`: a built-in arm rig skinned three ways, cached, measured and pictured.

``demo_rig()`` builds the rig (no data files).
"""

from animkit.demo.rig import DemoRig, demo_rig

__all__ = ["DemoRig", "demo_rig"]
