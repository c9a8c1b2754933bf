"""The vector backend: the protocol's trials on ``gymnasium.vector`` envs, ``num_envs`` at a
time per stage, all slots stepping together through one batched ``policy.act_batch`` call.

The policy RNG is seeded once per stage, so outcomes are reproducible for a given ``num_envs``
but not equal to the pool backend's (which seeds per trial).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector.utils import create_empty_array

from modex_policies.evaluation.guards import exit_with
from modex_policies.evaluation.protocol import EnvFactory, PolicyFactory, TrialSpec, trial_options
from modex_policies.evaluation.trial import invalid_row, outcome_row, seed_everything

#: The final step's info fields that a vector trial's row carries (those ``run_trial`` reads:
#: success and the failure breakdown).
FINAL_INFO_KEYS = ("is_success", "os_respected", "target_dz", "target_held", "held", "history")


class TrialSlot(gymnasium.Wrapper):
    """One env of a vector rollout: a slot that runs one trial after another.

    ``reset`` takes its options from ``trial_options`` (set per env with
    ``VectorEnv.set_attr``, since a vector reset passes one options dict to every env); a reset
    the env refuses with ``ValueError`` is reported in ``info["trial_error"]`` instead of
    killing the worker; after its episode ends the slot stands still (``step`` returns the last
    observation, reward 0, truncated) until it is reset, so a lock-step vector env can go on
    with the other slots.
    """

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self.trial_options: dict[str, Any] | None = None
        self._done = True
        self._last_obs = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        try:
            obs, info = self.env.reset(seed=seed, options=options or self.trial_options)
        except ValueError as e:
            self._done = True
            if self._last_obs is None:
                self._last_obs = create_empty_array(self.observation_space, n=None, fn=np.zeros)
            return self._last_obs, {"trial_error": str(e)}
        self._done, self._last_obs = False, obs
        return obs, info

    def step(self, action):
        if self._done:
            return self._last_obs, 0.0, False, True, {"idle": True}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._done, self._last_obs = terminated or truncated, obs
        return obs, reward, terminated, truncated, info


def _slot_env(env_factory: EnvFactory, stage: int, parent_pid: int | None = None) -> TrialSlot:
    """A slot env; in a worker process of an async vector env (``parent_pid`` given) the
    worker also ends once that parent dies (the vector env also builds one slot in the parent
    itself, to read the spaces: that one watches nothing)."""
    if parent_pid is not None and os.getpid() != parent_pid:
        exit_with(parent_pid)
    return TrialSlot(env_factory(stage))


def make_trial_vector_env(env_factory: EnvFactory, stage: int, num_envs: int):
    """``num_envs`` :class:`TrialSlot` envs of ``stage`` in one ``gymnasium.vector`` env
    (async, one process per env, with autoreset off: the runner resets slots itself)."""
    mode = gymnasium.vector.AutoresetMode.DISABLED
    if num_envs == 1:
        fns = [functools.partial(_slot_env, env_factory, stage)]
        return gymnasium.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    fns = [functools.partial(_slot_env, env_factory, stage, os.getpid())] * num_envs
    return gymnasium.vector.AsyncVectorEnv(fns, context="spawn", autoreset_mode=mode)


def _info_at(infos: dict[str, Any], key: str, i: int, default: Any = None) -> Any:
    """Env ``i``'s value of ``key`` in a vector env's merged info dict (``_key`` is the mask)."""
    if key in infos and infos.get(f"_{key}", np.ones(i + 1, bool))[i]:
        return infos[key][i]
    return default


def run_vector_trials(
    policy_factory: PolicyFactory,
    env_factory: EnvFactory,
    specs: Sequence[TrialSpec],
    num_envs: int,
    torch_threads: int = 1,
    on_trial: Callable[[dict], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``specs`` on ``gymnasium.vector`` envs, ``num_envs`` trials at a time per stage.

    Every slot runs one trial after another; all slots step together through one
    ``policy.act_batch`` call, and a slot whose trial ended is reset to the next trial (its
    policy state too, ``policy.reset(env_ids=[i])``). Rows as :func:`run_trial`'s.
    """
    import torch  # here, not at the top: a light import of the protocol needs no torch

    torch.set_num_threads(torch_threads)
    policy = policy_factory()
    if getattr(policy, "requires_env", False):
        raise ValueError(
            f"{type(policy).__name__} reads its env's simulator and runs on the "
            "pool backend only (the vector backend's envs live in other processes)"
        )
    rows: list[dict[str, Any]] = []

    def record(row: dict[str, Any]) -> None:
        rows.append(row)
        if on_trial is not None:
            on_trial(row)

    for stage in sorted({s.stage for s in specs}):
        group = [s for s in specs if s.stage == stage]
        n = min(num_envs, len(group))
        envs = make_trial_vector_env(env_factory, stage, n)
        try:
            seed_everything(group[0].env_seed)
            policy.reset()
            _run_stage_group(envs, policy, group, record)
        finally:
            envs.close()
    return rows


class _StageGroup:
    """The trials of one stage on one vector env: each slot runs one trial after another, a
    slot whose trial ended is reset to the next one (in protocol order)."""

    def __init__(self, envs, policy, group: list[TrialSpec], record: Callable[[dict], None]):
        self.envs, self.policy, self.record = envs, policy, record
        self.n = n = envs.num_envs
        self.pending = list(reversed(group))  # pop() takes them in protocol order
        self.current: list[TrialSpec | None] = [None] * n
        self.steps = np.zeros(n, dtype=np.int64)
        self.table_steps = np.zeros(n, dtype=np.int64)
        self.obs = None

    def run(self) -> None:
        self.start(np.arange(self.n))
        while any(c is not None for c in self.current):
            ended = self.step()
            if ended and self.pending:
                self.start(np.array(ended))

    def start(self, slots: np.ndarray) -> None:
        """Reset the given slots to their next trials (again where a reset was refused)."""
        todo = [int(i) for i in slots]
        while todo and self.pending:
            todo = todo[: len(self.pending)]
            for i in todo:
                self.current[i] = self.pending.pop()
            todo = self._reset(todo)

    def _reset(self, todo: list[int]) -> list[int]:
        """Reset slots ``todo`` to their current trials; returns the slots the env refused."""
        n, current = self.n, self.current
        mask = np.zeros(n, dtype=bool)
        mask[todo] = True
        self.envs.set_attr(
            "trial_options", [trial_options(current[i]) if current[i] else None for i in range(n)]
        )
        seeds = [current[i].env_seed if mask[i] else None for i in range(n)]
        self.obs, infos = self.envs.reset(seed=seeds, options={"reset_mask": mask})
        refused = []
        for i in todo:
            error = _info_at(infos, "trial_error", i)
            if error is not None:
                self.record(invalid_row(current[i], error))
                current[i] = None
                refused.append(i)
        started = [i for i in todo if i not in refused]
        if started:
            self.policy.reset(env_ids=started)
            self.steps[started] = 0
            self.table_steps[started] = 0
        return refused

    def step(self) -> list[int]:
        """One batched step of every slot; records the trials that ended, returns their slots."""
        actions = self.policy.act_batch(self.obs)
        self.obs, _, terminated, truncated, infos = self.envs.step(actions)
        ended = []
        for i, spec in enumerate(self.current):
            if spec is None:
                continue
            self.steps[i] += 1
            self.table_steps[i] += bool(_info_at(infos, "hand_table", i, False))
            if terminated[i] or truncated[i]:
                final = {k: v for k in FINAL_INFO_KEYS if (v := _info_at(infos, k, i)) is not None}
                row = outcome_row(
                    spec, final, int(self.steps[i]), hand_table_steps=int(self.table_steps[i])
                )
                self.record(row)
                self.current[i] = None
                ended.append(i)
        return ended


def _run_stage_group(envs, policy, group: list[TrialSpec], record) -> None:
    _StageGroup(envs, policy, group, record).run()


@dataclass
class VectorBackend:
    """``num_envs`` envs in a ``gymnasium.vector.AsyncVectorEnv`` per stage, one batched
    ``policy.act_batch`` per step (the interface of the runners' other backends)."""

    num_envs: int = 2
    torch_threads: int = 1

    def run(
        self,
        policy_factory: PolicyFactory,
        env_factory: EnvFactory,
        specs: list[TrialSpec],
        done: Callable[[dict], None],
    ) -> list[dict[str, Any]]:
        return run_vector_trials(
            policy_factory, env_factory, specs, self.num_envs, self.torch_threads, on_trial=done
        )
