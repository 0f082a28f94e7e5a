"""Skeletons, animation clips, skinning (LBS, DQS, CoR) and blend shapes (RTR4 §4.4–4.5).

- ``skeleton.Skeleton``: joint hierarchy (any input order, sorted topologically), bind and rest
  transforms; ``evaluate(clip, times)`` → skinning transforms B_i(t) M_i⁻¹ ``(F, J, 4, 4)``.
- ``clip.Clip``: TRS keys and blend-shape weight channels, sampled by lerp/slerp/squad.
- ``influences.Influences``: validated ``(V, k)`` joint indices and weights.
- ``skinning.lbs`` / ``dqs`` / ``cor``: pure functions of arrays, all frames at once.
- ``cor.centers_of_rotation``: the Le & Hodgins precomputation (memoized, optional disk cache).
- ``blendshapes``: ``BlendShape`` (sparse, in-betweens, normal offsets), ``apply_blend_shapes``,
  ``linear_morph`` (eq. 4.60).
- ``synthetic``: rigs made in code (two-bone cylinder, 35k-vertex chain) and mesh volume.
"""
