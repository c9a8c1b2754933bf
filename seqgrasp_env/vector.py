"""The native vector env of SeqGrasp-v0: N envs in one process, physics on C threads.

``gym.make_vec("SeqGrasp-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds
:class:`SeqGraspVectorEnv`. Each env keeps its own ``MjModel``/``MjData`` (a reset configures
the object slots *in the model*, so envs with different objects cannot share one model) and the
arm's OSC runs inside MuJoCo's step (the ``seqgrasp.osc`` plugin), so a control step of env i is
``mj_step(m_i, d_i, 25)`` plus its task bookkeeping. The N steps run on a thread pool: MuJoCo's
Python bindings release the GIL inside ``mj_step`` and ``mj_multiRay``, so the physics and the
ray casting of different envs run in parallel on C threads, while the small numpy bookkeeping
takes turns on the GIL. Every env runs exactly the calls of a single ``SeqGraspEnv`` on its own
data, so the results equal N single envs stepped with the same seeds and actions (tested).

Why not ``mujoco.rollout``: it returns the states of the rolled-out steps but not the solver's
warm start or the derived quantities (contacts, site poses) the task reads after a step;
restoring them would need an extra ``mj_forward`` per env and would not continue bit-identically
(the warm start of the next step would be lost).

Episodes end like ``gym.make``'s: truncation after ``max_episode_steps`` (the registered 150),
or at once on a physics blow-up; the next ``step`` resets the env that ended (Gymnasium's
``AutoresetMode.NEXT_STEP``: that step returns the reset observation, reward 0, no flags).
``reset(options=...)`` passes the same options to every env; ``options={"reset_mask": mask}``
resets only the envs of a boolean (N,) mask (the others keep their state), and
``options={"env_options": [dict_0, ..., dict_{N-1}]}`` gives env i its own options on top of
the shared ones (fine-tuning starts each env at its own stage, OS and history).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from seqgrasp_env.env import SeqGraspEnv
from seqgrasp_env.spaces import DEFAULT_HORIZON
from seqgrasp_env.validation import check_mapping, check_real_dtype


class SeqGraspVectorEnv(VectorEnv):
    """N :class:`SeqGraspEnv` stepped together on a thread pool.

    Args:
        num_envs: N.
        max_episode_steps: the stage horizon (``gym.make_vec`` passes the registered 150).
        num_threads: threads of the pool (default: the CPU count, at most N).
        **env_kwargs: :class:`SeqGraspEnv` arguments, the same for every env (stage, reward,
            point cloud, ...).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        max_episode_steps: int | None = DEFAULT_HORIZON,
        num_threads: int | None = None,
        **env_kwargs: Any,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if env_kwargs.get("render_mode") is not None:
            raise ValueError("SeqGraspVectorEnv does not render; use gym.make for render_mode")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.envs = [SeqGraspEnv(**env_kwargs) for _ in range(num_envs)]
        first = self.envs[0]
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        threads = min(num_envs, num_threads or os.cpu_count() or 1)
        self._threads = threads
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="seqgrasp-vec")
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._obs = [None] * num_envs
        self._buffer = create_empty_array(self.single_observation_space, num_envs, fn=np.zeros)

    # ---- Gymnasium API --------------------------------------------------------------------

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ):
        self._check_open()
        options = check_mapping(options, "reset options")
        mask = options.pop("reset_mask", None)
        per_env = self._per_env_options(options.pop("env_options", None), options)
        mask = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        seeds = self._seeds(seed)
        ids = np.flatnonzero(mask)
        never = [i for i in range(self.num_envs) if self._obs[i] is None and not mask[i]]
        if never or not ids.size:
            raise ValueError(
                "reset_mask must select at least one env, and the first reset every "
                f"env (never reset: {never})"
            )
        results = self._map(
            lambda i: self.envs[i].reset(seed=seeds[i], options=per_env[i] or None), ids
        )
        env_infos: list[dict | None] = [None] * self.num_envs
        for i, (obs, info) in zip(ids, results, strict=True):
            self._obs[i] = obs
            self._elapsed[i] = 0
            self._autoreset[i] = False
            env_infos[i] = info
        return self._batched_obs(), merge_infos(env_infos)

    def step(self, actions):
        self._check_open()
        actions = check_real_dtype(np.asarray(actions), "actions")
        if actions.shape != self.action_space.shape:
            raise ValueError(
                f"actions must have shape {self.action_space.shape}, got {actions.shape}"
            )
        if any(o is None for o in self._obs):
            raise RuntimeError("call reset() before step()")
        # Checked here, before any env steps: an env refusing its action on a worker thread
        # would leave the others stepped and the batch out of lock-step.
        bad = np.flatnonzero(~np.isfinite(actions).all(axis=1))
        if bad.size:
            raise ValueError(f"actions of envs {bad.tolist()} hold NaN or inf")
        results = self._map(lambda i: self._step_one(i, actions[i]), range(self.num_envs))
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        env_infos = []
        for i, (obs, reward, term, trunc, info) in enumerate(results):
            self._obs[i] = obs
            rewards[i], terminated[i], truncated[i] = reward, term, trunc
            env_infos.append(info)
        self._autoreset = terminated | truncated
        return self._batched_obs(), rewards, terminated, truncated, merge_infos(env_infos)

    def close_extras(self, **kwargs: Any) -> None:
        self._pool.shutdown(wait=True)
        for env in self.envs:
            env.close()

    # ---- helpers ------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError(
                "the env is closed (close() shut its envs and thread pool down): make a new one"
            )

    def _step_one(self, i: int, action: np.ndarray):
        """One env's step, or its reset when its episode ended at the previous step."""
        env = self.envs[i]
        if self._autoreset[i]:
            obs, info = env.reset()
            self._elapsed[i] = 0
            return obs, 0.0, False, False, info
        obs, reward, terminated, truncated, info = env.step(action)
        self._elapsed[i] += 1
        if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
            truncated = True
        return obs, reward, terminated, truncated, info

    def _map(self, fn, ids) -> list:
        """``[fn(i) for i in ids]``, the ids split into one contiguous chunk per thread (one
        task per thread rather than per env: less pool overhead, same calls per env)."""
        ids = list(ids)
        chunks = [
            c for c in np.array_split(np.asarray(ids, dtype=np.int64), self._threads) if c.size
        ]
        parts = self._pool.map(lambda chunk: [fn(int(i)) for i in chunk], chunks)
        return [r for part in parts for r in part]

    def _per_env_options(self, env_options, shared: dict[str, Any]) -> list[dict[str, Any]]:
        """Each env's reset options: the shared ones updated by its entry of ``env_options``
        (a list of N dicts or None; RL rollouts start every env at its own stage and OS)."""
        if env_options is None:
            return [shared] * self.num_envs
        if isinstance(env_options, dict) or len(env_options) != self.num_envs:
            raise ValueError(
                f"options['env_options'] must be a list of {self.num_envs} dicts "
                "(or None entries), one per env"
            )
        return [
            {**shared, **check_mapping(opts, f"options['env_options'][{i}]")}
            for i, opts in enumerate(env_options)
        ]

    def _seeds(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)):
            return [int(seed) + i for i in range(self.num_envs)]  # as Gymnasium's vector envs
        if len(seed) != self.num_envs:
            raise ValueError(f"a list of seeds needs {self.num_envs} entries, got {len(seed)}")
        return list(seed)

    def _batched_obs(self) -> dict[str, np.ndarray]:
        """The N observations stacked per key (fresh arrays: callers may keep them)."""
        out = concatenate(self.single_observation_space, self._obs, self._buffer)
        return {k: v.copy() for k, v in out.items()}


def merge_infos(infos: list[dict | None]) -> dict[str, np.ndarray]:
    """Per-env info dicts -> Gymnasium's vector info layout, one key at a time: ``info[k]`` an
    (N,) array (bool / int / float where every present value is one, object otherwise) and
    ``info["_" + k]`` the (N,) mask of the envs that reported ``k``; equal-shape arrays are
    stacked to (N, ...). What ``VectorEnv._add_info``
    builds env by env, at O(keys) rather than O(keys x N) numpy calls (flat dicts only, as
    SeqGraspEnv's)."""
    n = len(infos)
    keys = dict.fromkeys(k for info in infos if info for k in info)
    out: dict[str, np.ndarray] = {}
    for k in keys:
        mask = np.array([info is not None and k in info for info in infos])
        values = [info[k] for info, m in zip(infos, mask, strict=True) if m]
        kinds = {type(v) for v in values}
        if kinds == {np.ndarray} and len({(v.shape, v.dtype) for v in values}) == 1:
            arr = np.zeros((n, *values[0].shape), dtype=values[0].dtype)  # as _add_info
            arr[mask] = np.stack(values)
            out[k], out[f"_{k}"] = arr, mask
            continue
        if kinds <= {bool, np.bool_}:
            arr = np.zeros(n, dtype=bool)
        elif kinds <= {int, np.int64, np.int32}:
            arr = np.zeros(n, dtype=np.int64)
        elif kinds <= {float, np.float64, np.float32, int}:
            arr = np.zeros(n, dtype=np.float64)
        else:
            arr = np.full(n, None, dtype=object)
            for i, v in zip(np.flatnonzero(mask), values, strict=True):
                arr[i] = v
            out[k], out[f"_{k}"] = arr, mask
            continue
        arr[mask] = values
        out[k], out[f"_{k}"] = arr, mask
    return out
