"""animkit: animation evaluation, vertex-cache compression and preview rendering.

Subpackages are imported on demand (``animkit.math``, ``animkit.anim``, ``animkit.cache``,
``animkit.render``, ``animkit.io``) so that a script pays only for what it uses.
"""

__version__ = "0.1.0"
