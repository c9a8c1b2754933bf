"""The runners of the protocol's trials: ``EvalRunner(config).run(policy_factory) -> metrics``
(Diffusion Policy's env-runner shape), on one of three backends that share one interface,
``backend.run(policy_factory, env_factory, specs, done) -> rows``:

- :class:`PoolBackend`: one trial at a time per worker process (``policy.act``); per-trial RNG
  seeding makes the rows independent of the worker count;
- :class:`RayBackend`: the pool's per-trial tasks on Ray actors, so its rows equal the pool's;
- :class:`~modex_policies.evaluation.vector.VectorBackend`: ``num_envs`` envs in one
  ``gymnasium.vector`` env, one batched ``policy.act_batch`` per step.

Every backend takes any registered policy (a factory of a
:class:`~modex_policies.core.interface.Policy`) and returns ``episodes.csv`` rows.
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from modex_policies.evaluation.guards import exit_with
from modex_policies.evaluation.protocol import (
    EnvFactory,
    EvalConfig,
    PolicyFactory,
    TrialSpec,
    make_seqgrasp_env,
    trial_specs,
)
from modex_policies.evaluation.stats import summarize
from modex_policies.evaluation.trial import (
    build_with_action_steps,
    build_with_test_time,
    run_trial,
)
from modex_policies.evaluation.vector import VectorBackend


def map_on_workers(
    initializer: Callable[..., None],
    initargs: tuple,
    task: Callable[[Any], Any],
    items: Sequence[Any],
    workers: int,
    on_result: Callable[[Any], None],
    teardown: Callable[[], None],
) -> None:
    """``task(item)`` for every item, ``on_result`` per result as it finishes: in this process
    for ``workers <= 1`` (``initializer(*initargs)`` first, ``teardown()`` after, even on error),
    else on ``workers`` spawned processes each initialised once (spawn: a fork would inherit
    MuJoCo/torch thread state). The stage-trial pool and the full-sequence pool both run on it."""
    if workers <= 1:
        initializer(*initargs)
        try:
            for item in items:
                on_result(task(item))
        finally:
            teardown()
        return
    with ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=start_worker,
        initargs=(os.getpid(), initializer, initargs),
    ) as pool:
        for fut in as_completed([pool.submit(task, item) for item in items]):
            on_result(fut.result())


def start_worker(parent_pid: int, initializer: Callable[..., None], initargs: tuple) -> None:
    """A worker process's initialiser: end it once ``parent_pid`` dies (a killed run leaves no
    worker holding a policy and an env), then ``initializer(*initargs)``."""
    exit_with(parent_pid)
    initializer(*initargs)


_WORKER: dict[str, Any] = {}


def _init_worker(
    policy_factory: PolicyFactory, env_factory: EnvFactory, torch_threads: int
) -> None:
    import torch  # here, not at the top: the parent process of a pool needs no torch

    torch.set_num_threads(torch_threads)
    _WORKER.clear()
    _WORKER.update(policy=policy_factory(), env_factory=env_factory, envs={})


def _worker_trial(spec: TrialSpec) -> dict[str, Any]:
    envs = _WORKER["envs"]
    if spec.stage not in envs:
        envs[spec.stage] = _WORKER["env_factory"](spec.stage)
    row = run_trial(_WORKER["policy"], envs[spec.stage], spec)
    if row.pop("crashed", False):  # its state is suspect: the next trial gets a fresh env
        envs.pop(spec.stage).close()
    return row


def _close_worker_envs() -> None:
    for env in _WORKER.get("envs", {}).values():
        env.close()
    _WORKER.clear()


Done = Callable[[dict[str, Any]], None]


@dataclass
class PoolBackend:
    """Trials spread over ``workers`` spawned processes (in this process for ``workers <= 1``),
    each holding one policy and one env per stage."""

    workers: int = 2
    torch_threads: int = 1

    def run(
        self,
        policy_factory: PolicyFactory,
        env_factory: EnvFactory,
        specs: list[TrialSpec],
        done: Done,
    ) -> list[dict[str, Any]]:
        results: list[dict] = []

        def collect(row: dict) -> None:
            results.append(row)
            done(row)

        map_on_workers(
            _init_worker,
            (policy_factory, env_factory, self.torch_threads),
            _worker_trial,
            specs,
            self.workers,
            collect,
            _close_worker_envs,
        )
        return results


@dataclass
class RayBackend:
    """The pool backend's tasks on Ray actors: each actor holds one policy and its envs
    (``_init_worker``) and runs ``_worker_trial`` per spec; ``ActorPool`` hands out specs. A
    local ``ray.init(num_cpus=workers)`` unless ``address`` names a cluster."""

    workers: int = 2
    torch_threads: int = 1
    address: str | None = None

    def run(
        self,
        policy_factory: PolicyFactory,
        env_factory: EnvFactory,
        specs: list[TrialSpec],
        done: Done,
    ) -> list[dict[str, Any]]:
        try:  # here, not at the top: ray is an optional dependency
            import ray
            from ray.util import ActorPool
        except ImportError as e:
            raise RuntimeError("the ray backend needs ray: pip install 'seqgrasp[bench]'") from e
        started = not ray.is_initialized()
        if started:
            self._init(ray)
        n = max(1, min(self.workers, len(specs)))
        actor = ray.remote(num_cpus=1)(_RayTrialWorker)
        actors = [actor.remote(policy_factory, env_factory, self.torch_threads) for _ in range(n)]
        results = []
        try:
            for row in ActorPool(actors).map_unordered(lambda a, spec: a.run.remote(spec), specs):
                results.append(row)
                done(row)
        finally:
            for a in actors:
                ray.kill(a)
            if started:
                ray.shutdown()
        return results

    def _init(self, ray) -> None:
        if self.address is None:
            ray.init(
                num_cpus=max(self.workers, 1),
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        else:
            ray.init(address=self.address, log_to_driver=False)


class _RayTrialWorker:
    """A Ray actor running trials like a pool worker process (same initialiser, same trial)."""

    def __init__(self, policy_factory: PolicyFactory, env_factory: EnvFactory, torch_threads: int):
        _init_worker(policy_factory, env_factory, torch_threads)

    def run(self, spec: TrialSpec) -> dict[str, Any]:
        return _worker_trial(spec)


def make_backend(config: EvalConfig):
    """The backend ``config.backend`` names, with the config's workers, envs and threads."""
    if config.backend == "vector":
        return VectorBackend(config.num_envs, config.torch_threads)
    if config.backend == "ray":
        return RayBackend(config.workers, config.torch_threads, config.ray_address)
    return PoolBackend(config.workers, config.torch_threads)


class EvalRunner:
    """``EvalRunner(config).run(policy_factory) -> metrics`` (Diffusion Policy env_runner style).

    Args:
        config: the protocol.
        env_factory: ``stage -> env``; default :func:`make_seqgrasp_env` with the config's
            id, horizon and kwargs. Must be picklable when ``workers > 1`` (a module-level
            function or ``functools.partial``).
    """

    def __init__(self, config: EvalConfig, env_factory: EnvFactory | None = None):
        self.config = config
        self.env_factory = env_factory or functools.partial(
            make_seqgrasp_env, env_id=config.env_id, horizon=config.horizon, **config.make_kwargs()
        )
        self.results: list[dict[str, Any]] = []

    def run(self, policy_factory: PolicyFactory) -> dict[str, float]:
        """Run every trial; ``policy_factory()`` builds a fresh policy in each worker.

        The per-trial rows are kept in ``self.results``.
        """
        self.results = sorted(
            self.run_specs(policy_factory, trial_specs(self.config)), key=lambda r: r["env_seed"]
        )
        refused = [r for r in self.results if not r["valid"]]
        if refused and self.config.strict:
            listed = "; ".join(
                f"seed {r['env_seed']} stage {r['stage']} {r['opposition']} "
                f"history {r['history'] or '-'}: {r['error']}"
                for r in refused[:5]
            )
            raise RuntimeError(
                f"{len(refused)} of {len(self.results)} trials could not run and "
                f"the protocol is strict (e.g. {listed})"
            )
        return summarize(self.results, self.config)

    def run_specs(
        self,
        policy_factory: PolicyFactory,
        specs: Sequence[TrialSpec],
        on_trial: Callable[[dict], None] | None = None,
        desc: str = "eval",
    ) -> list[dict[str, Any]]:
        """Run exactly ``specs`` (any subset of the protocol's, e.g. those a cache lacks) on
        the configured backend; ``on_trial(row)`` runs in this process as each trial ends (in
        completion order), so a caller can persist rows one by one."""
        bar = tqdm(total=len(specs), desc=desc, unit="ep", disable=not self.config.show_progress)
        if self.config.n_action_steps is not None:
            policy_factory = functools.partial(
                build_with_action_steps, policy_factory, self.config.n_action_steps
            )
        if self.config.test_time:
            policy_factory = functools.partial(
                build_with_test_time, policy_factory, self.config.test_time
            )

        def done(row: dict[str, Any]) -> None:
            bar.update(1)
            if on_trial is not None:
                on_trial(row)

        try:
            backend = make_backend(self.config)
            return backend.run(policy_factory, self.env_factory, list(specs), done)
        finally:
            bar.close()
