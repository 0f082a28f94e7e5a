"""Pure, vectorized math over NumPy arrays: quaternions, dual quaternions, affine transforms,
projections and mesh geometry. Imports nothing else of animkit except ``animkit.errors``."""
