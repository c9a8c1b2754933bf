"""How ``SeqGrasp-v0`` is made by ``gymnasium.make``: the entry point and its env checker.

Gymnasium's ``PassiveEnvChecker`` marks its first ``reset`` as checked before the env runs it,
so when that first reset raises (a bad option, e.g. an OS that is already in the grasp history)
the checker keeps no reset data and every later ``step`` fails with ``TypeError: cannot unpack
non-iterable NoneType`` (gymnasium 1.4, ``wrappers/common.py``). SeqGrasp's reset raises on bad
options by design, so the registration disables Gymnasium's default checker and the entry point
applies :class:`ResetSafeEnvChecker` instead: the same checks, with a first reset that only
counts once it succeeded. ``gym.make("SeqGrasp-v0")`` thus stays checked and stays usable
after a refused reset.

``gym.make_vec("SeqGrasp-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds
the native vector env :class:`seqgrasp_env.vector.SeqGraspVectorEnv` (N envs in one process,
physics on C threads).

The horizon is ``max_episode_steps`` (:data:`SeqGraspEnv.DEFAULT_HORIZON` = 150), applied by
Gymnasium's ``TimeLimit``; ``gym.make(..., max_episode_steps=H)`` changes it, and
``env.spec.max_episode_steps`` reports it.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium
from gymnasium.envs.registration import EnvSpec, register, registry

from seqgrasp_env.spaces import DEFAULT_HORIZON  # the registered max_episode_steps

ENV_ID = "SeqGrasp-v0"
#: The whole three-object task in one episode (:mod:`seqgrasp_env.sequence`).
SEQUENCE_ENV_ID = "SeqGrasp-Sequence-v0"
#: SeqGrasp-v0 under a real cell's perturbations (:mod:`seqgrasp_env.robustness`).
ROBUST_ENV_ID = "SeqGrasp-Robust-v0"


class ResetSafeEnvChecker(gymnasium.wrappers.PassiveEnvChecker):
    """Gymnasium's passive env checker, except that a first ``reset`` that raises is not
    counted as the checked one."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        first = not self.checked_reset
        try:
            return super().reset(seed=seed, options=options)
        except Exception:
            if first:
                self.checked_reset = False
            raise

    @property
    def spec(self) -> EnvSpec | None:
        # The checker comes from the entry point; the spec must not ask make() for a second one.
        if self._cached_spec is None and self.env.spec is not None:
            self._cached_spec = copy.deepcopy(self.env.spec)
            self._cached_spec.disable_env_checker = True
        return self._cached_spec


def make_env(**kwargs: Any) -> gymnasium.Env:
    """Entry point of ``SeqGrasp-v0``: a :class:`SeqGraspEnv` inside
    :class:`ResetSafeEnvChecker`."""
    # Imported here: the registration runs at ``import seqgrasp_env`` and stays free of MuJoCo.
    from seqgrasp_env.env import SeqGraspEnv

    return ResetSafeEnvChecker(SeqGraspEnv(**kwargs))


def register_envs() -> None:
    """Register ``SeqGrasp-v0``, ``SeqGrasp-Sequence-v0`` and ``SeqGrasp-Robust-v0``
    (idempotent). A string entry point keeps the registration free of MuJoCo imports and lets
    Minari's ``recover_environment()`` find the env again."""
    if ENV_ID not in registry:
        register(
            id=ENV_ID,
            entry_point="seqgrasp_env.registration:make_env",
            vector_entry_point="seqgrasp_env.vector:SeqGraspVectorEnv",
            max_episode_steps=DEFAULT_HORIZON,
            disable_env_checker=True,
        )
    if SEQUENCE_ENV_ID not in registry:
        # No max_episode_steps: each stage has its own budget (stage_horizon), at most 3 x 150.
        register(
            id=SEQUENCE_ENV_ID,
            entry_point="seqgrasp_env.sequence:make_sequence_env",
            disable_env_checker=True,
        )
    if ROBUST_ENV_ID not in registry:
        register(
            id=ROBUST_ENV_ID,
            entry_point="seqgrasp_env.robustness:make_robust_env",
            max_episode_steps=DEFAULT_HORIZON,
            disable_env_checker=True,
        )
