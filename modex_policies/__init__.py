"""The MoDex policy zoo: the shared policy interface, MoDex-BC and its BC pre-training.

Modules: ``config`` (ModexConfig, TrainConfig, profiles), ``interface`` (Policy,
ChunkedPolicy), ``networks`` (point / context encoders, conditional U-Net), ``scheduler``
(DDPM/DDIM with per-step Gaussians), ``modex`` (ModexPolicy), ``checkpoint``, ``train``,
``evaluate``. Import heavy modules directly (``from modex_policies.modex.policy import ModexPolicy``).
"""
