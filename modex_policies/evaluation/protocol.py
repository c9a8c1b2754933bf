"""The paper's evaluation protocol on SeqGrasp-v0: its configuration, seeds and trial specs.

Protocol (paper Sec. "Evaluation protocol", Table 1): every OS (f1..f4) at every stage (1..3),
``trials_per_os`` = 20 trials per OS per stage and evaluation seed (80 per stage, 240 per
seed), 3 seeds; the per-stage success rate is reported as mean and std over seeds. A trial is
a success if ``info["is_success"]`` is True at its final step. Seeds are fixed and shared by
every method: the env seed of a trial is :func:`episode_seed` (seed, stage, OS, trial), from
``start_seed`` = 100000 on (Diffusion Policy's test-seed range, disjoint from the expert's data
collection seeds), and the policy's torch/numpy/python RNGs are seeded with the same number
before the trial, so a result does not depend on how trials are spread over worker processes.

Stage 2/3 start states come from the env's bank, in one of two named protocol variants
(:mod:`seqgrasp_env.protocol`): ``feasible`` (the default, the headline) draws the trial's grasp
history from the fixed feasible list by the trial's seed and asks the env for a start state with
exactly that history (``options={"stage": i, "opposition": os, "history": h}``); ``all`` lets
the env draw any banked start state whose history lacks the OS (``{"stage", "opposition"}``).
A trial that cannot run (the env refuses the options, e.g. no banked state with that history)
counts as a failure: the denominator is always every trial of the protocol (80 per stage per
seed); the refused trials are counted (``n_invalid``) and listed in ``episodes.csv``, and
``EvalConfig(strict=True)`` (``--strict``, the paper profile) refuses to report with any.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
from modex_policies.core.sensor import sensor_kwargs
from seqgrasp_env.bank import check_bank_file, default_eval_bank_path
from seqgrasp_env.data.episode_files import format_sequence, parse_sequence
from seqgrasp_env.opposition import os_names
from seqgrasp_env.protocol import PROTOCOLS, feasible_histories

PolicyFactory = Callable[[], Any]  # () -> modex_policies.core.interface.Policy
EnvFactory = Callable[[int], Any]  # stage -> gymnasium.Env
#: Where trials run: worker processes, or batched on gymnasium.vector envs.
BACKENDS = ("pool", "vector", "ray")
#: Named trial splits: the start-state bank and the first env seed a run draws its trials from.
#: ``evaluation`` is for the published tables (once per published file); ``development`` is for
#: every choice made before them (budgets, iteration counts, T_a, early stopping, which file to
#: ship): the training bank and env seeds from 200000, disjoint from the evaluation seeds
#: (100000-199999), the full sequences (300000 on) and the expert's collection (2**20 on).
TRIAL_SPLITS = {"evaluation": ("evaluation", 100_000), "development": ("training", 200_000)}
#: Seeds 0..9 keep a split inside its own 100000 env seeds (:func:`episode_seed` steps 10000 a
#: seed); from seed 10 on the evaluation split would run development trials.
MAX_SPLIT_SEED = 9


@dataclass
class EvalConfig:
    """Evaluation protocol (defaults: the paper's).

    Attributes:
        env_id: registered Gymnasium id.
        horizon: steps per stage episode (``gym.make``'s ``max_episode_steps``); None = the
            registered one (150).
        stages: grasp stages to evaluate (paper: 1, 2, 3).
        oppositions: OSes to evaluate (paper: all four).
        trials_per_os: trials per OS per stage per seed (paper: 20).
        seeds: evaluation seeds (paper: 3).
        start_seed: first env seed (Diffusion Policy's test seeds start at 100000).
        workers: worker processes of the ``pool`` backend; <= 1 runs in this process.
        backend: ``"pool"`` (default: one trial at a time per worker process, ``policy.act``;
            per-trial RNG seeding makes results independent of the worker count) or
            ``"vector"`` (``num_envs`` envs in a ``gymnasium.vector.AsyncVectorEnv``, one
            batched ``policy.act_batch`` per step; the policy RNG is seeded once per stage, so
            outcomes are reproducible for a given ``num_envs`` but not equal to ``pool``'s).
            ``"ray"``: the same per-trial tasks as ``pool`` on ``workers`` Ray actors
            (``ray.util.ActorPool``), so its rows equal ``pool``'s for the same specs; a local
            ``ray.init(num_cpus=workers)`` unless ``ray_address`` names a cluster.
        num_envs: envs of the ``vector`` backend (one per core is a good start).
        ray_address: the ``ray`` backend's cluster (``ray.init(address=...)``, e.g. ``"auto"``
            or ``"ray://head:10001"``); None starts a local Ray with ``workers`` CPUs.
        torch_threads: torch threads per worker (pool, ray) or of this process (vector).
        env_kwargs: extra ``gymnasium.make`` keyword arguments.
        protocol: ``"feasible"`` or ``"all"`` (how stage 2/3 start states are drawn, above).
        bank: where stage 2/3 start states come from: ``"evaluation"`` (default; the packaged
            evaluation bank, collected with seeds of its own range, never training data),
            ``"training"`` (the env's default bank, built from the training dataset) or the
            path of a bank ``.npz``. An ``init_state_bank`` in ``env_kwargs`` takes precedence.
        split: a named trial split (:data:`TRIAL_SPLITS`) that sets ``bank`` and
            ``start_seed``: ``"evaluation"`` (the default, the tables) or ``"development"``
            (every choice before them). Giving ``"development"`` together with a ``bank`` or
            ``start_seed`` of its own is refused.
        strict: raise instead of reporting when a trial could not run (the paper profile).
        show_progress: tqdm bar.
        n_action_steps: a test-time Ta for chunked policies (actions executed per predicted
            chunk; None: the policy's own), set by the runner on every policy it builds, whatever
            the factory or backend. Recorded in the provenance and the summary.
            Choose it on development trials (``bank="training"`` and a ``start_seed`` outside
            100000 .. 199999), never on the evaluation seeds.
        test_time: ``(field, value)`` pairs set on the config of every policy the runner
            builds: fields that change no tensor, which the policy class lists in its
            ``TEST_TIME_FIELDS`` (BC-RNN's ``rollout``, SeqDiffuser's ``rank_candidates``); the
            labelled variants of the tables. Part of the cache key and the provenance.
    """

    env_id: str = "SeqGrasp-v0"
    horizon: int | None = None
    stages: tuple[int, ...] = (1, 2, 3)
    oppositions: tuple[str, ...] = tuple(os_names())
    trials_per_os: int = 20
    seeds: tuple[int, ...] = (0, 1, 2)
    start_seed: int = 100_000
    workers: int = 2
    backend: str = "pool"
    num_envs: int = 2
    ray_address: str | None = None
    torch_threads: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    protocol: str = "feasible"
    bank: str = "evaluation"
    split: str = "evaluation"
    strict: bool = False
    show_progress: bool = True
    n_action_steps: int | None = None
    test_time: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        self._apply_split()
        pairs = tuple(tuple(pair) for pair in self.test_time)
        if any(len(pair) != 2 or not isinstance(pair[0], str) for pair in pairs):
            raise ValueError(f"EvalConfig.test_time must be (field, value) pairs, got {pairs!r}")
        _refuse_duplicates("test_time", [name for name, _ in pairs])
        # one order for one set of settings: the cache key does not depend on how they were given
        self.test_time = tuple(sorted(pairs, key=lambda pair: pair[0]))
        self.stages, self.seeds = tuple(self.stages), tuple(self.seeds)
        self.oppositions = tuple(self.oppositions)
        if not self.stages or any(s not in (1, 2, 3) for s in self.stages):
            raise ValueError(
                f"EvalConfig.stages must be a non-empty subset of (1, 2, 3), got {self.stages}"
            )
        bad = [o for o in self.oppositions if o not in os_names()]
        if not self.oppositions or bad:
            raise ValueError(
                f"EvalConfig.oppositions must be a non-empty subset of {os_names()}, bad {bad}"
            )
        if not 1 <= self.trials_per_os <= 100:
            raise ValueError(
                f"EvalConfig.trials_per_os must be in 1..100, got {self.trials_per_os}"
            )
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ValueError(
                f"EvalConfig.seeds must be non-negative and non-empty, got {self.seeds}"
            )
        # A repeated entry would run the same trials twice and narrow the interval.
        for name in ("seeds", "stages", "oppositions"):
            _refuse_duplicates(name, getattr(self, name))
        _check_start_seed(self)
        self._check_run_options()

    def _apply_split(self) -> None:
        """``bank`` and ``start_seed`` from a named split other than the default."""
        if self.split not in TRIAL_SPLITS:
            raise ValueError(
                f"EvalConfig.split must be one of {tuple(TRIAL_SPLITS)}, got {self.split!r}"
            )
        if self.split != "evaluation" and max(self.seeds, default=0) > MAX_SPLIT_SEED:
            raise ValueError(
                f"EvalConfig.split={self.split!r} takes seeds 0..{MAX_SPLIT_SEED} (its own env "
                f"seed range), got {tuple(self.seeds)}"
            )
        if self.split == "evaluation":
            return
        # Its own values pass too: dataclasses.replace of a resolved config runs this again.
        if (self.bank, self.start_seed) not in (
            TRIAL_SPLITS["evaluation"],
            TRIAL_SPLITS[self.split],
        ):
            raise ValueError(
                f"EvalConfig.split={self.split!r} sets the bank and the start seed: give either "
                f"the split or --bank / --start-seed, not both (got bank {self.bank!r}, start "
                f"seed {self.start_seed})"
            )
        self.bank, self.start_seed = TRIAL_SPLITS[self.split]

    def _check_run_options(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(
                f"EvalConfig.protocol must be one of {PROTOCOLS}, got {self.protocol!r}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"EvalConfig.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.num_envs < 1:
            raise ValueError(f"EvalConfig.num_envs must be >= 1, got {self.num_envs}")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"EvalConfig.horizon must be >= 1, got {self.horizon}")
        if self.n_action_steps is not None and self.n_action_steps < 1:
            raise ValueError(
                f"EvalConfig.n_action_steps must be >= 1 or None, got {self.n_action_steps}"
            )
        if self.bank not in ("evaluation", "training"):
            if not Path(self.bank).is_file():
                raise ValueError(
                    f"EvalConfig.bank must be 'evaluation', 'training' or an existing "
                    f"bank file, got {self.bank!r}"
                )
            # A file of the wrong kind is refused here, before any trial, not trial by trial.
            check_bank_file(self.bank)

    def make_kwargs(self) -> dict[str, Any]:
        """``gymnasium.make`` keyword arguments of every evaluation env (the bank resolved)."""

        kwargs = dict(self.env_kwargs)
        if self.bank != "training":
            path = default_eval_bank_path() if self.bank == "evaluation" else Path(self.bank)
            kwargs.setdefault("init_state_bank", str(path))
        return kwargs


#: The largest env seed a trial may have: numpy, torch and the CSV readers take int64 seeds.
MAX_EPISODE_SEED = 2**63 - 1


def _refuse_duplicates(name: str, values: tuple) -> None:
    repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
    if repeated:
        raise ValueError(
            f"EvalConfig.{name} (--{name}) lists {', '.join(map(str, repeated))} more than once"
        )


def _check_start_seed(cfg: EvalConfig) -> None:
    """Every env seed the protocol derives from ``start_seed`` must fit :data:`MAX_EPISODE_SEED`
    (a larger one fails deep in torch, after the run started)."""
    top = episode_seed(
        0,
        max(cfg.seeds),
        max(cfg.stages),
        max(os_names().index(o) for o in cfg.oppositions),
        cfg.trials_per_os - 1,
    )
    if top > MAX_EPISODE_SEED:
        raise ValueError(f"EvalConfig.seeds (--seeds) {cfg.seeds} derive env seeds above 2**63-1")
    if not 0 <= cfg.start_seed <= MAX_EPISODE_SEED - top:
        raise ValueError(
            f"EvalConfig.start_seed (--start-seed) must be in 0..{MAX_EPISODE_SEED - top} "
            f"(its largest episode seed, start seed + {top}, must fit 0..2**63-1), "
            f"got {cfg.start_seed}"
        )


def split_of(cfg: EvalConfig) -> str:
    """The named split a config's trials come from, ``"custom"`` for any other bank / seeds."""
    if max(cfg.seeds) > MAX_SPLIT_SEED:  # its env seeds reach the next split's range
        return "custom"
    for name, (bank, start_seed) in TRIAL_SPLITS.items():
        if (cfg.bank, cfg.start_seed) == (bank, start_seed) and "init_state_bank" not in (
            cfg.env_kwargs
        ):
            return name
    return "custom"


def episode_seed(start_seed: int, seed: int, stage: int, os_index: int, trial: int) -> int:
    """Env (and policy RNG) seed of one trial; distinct for every (seed, stage, OS, trial)."""
    return start_seed + seed * 10_000 + (stage - 1) * 1_000 + os_index * 100 + trial


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its evaluation seed, stage, OS, index, env seed and (feasible protocol,
    stages 2/3) the grasp history its start state must have, ``"f2->f1"`` style ("" = any)."""

    seed: int
    stage: int
    opposition: str
    trial: int
    env_seed: int
    history: str = ""


def trial_history(protocol: str, stage: int, opposition: str, env_seed: int) -> str:
    """The start-state history of a trial: drawn uniformly from the feasible list by the
    trial's env seed (feasible protocol), or "" (stage 1, or the env's choice under ``all``)."""
    if protocol == "all" or stage == 1:
        return ""
    options = feasible_histories(stage, opposition)
    pick = np.random.default_rng([env_seed, 0x4157]).integers(len(options))
    return format_sequence(options[int(pick)])


def trial_specs(cfg: EvalConfig) -> list[TrialSpec]:
    """Every trial of the protocol, in a fixed order."""
    specs = []
    for seed in cfg.seeds:
        for stage in cfg.stages:
            for os_ in cfg.oppositions:
                for trial in range(cfg.trials_per_os):
                    env_seed = episode_seed(
                        cfg.start_seed, seed, stage, os_names().index(os_), trial
                    )
                    specs.append(
                        TrialSpec(
                            seed,
                            stage,
                            os_,
                            trial,
                            env_seed,
                            trial_history(cfg.protocol, stage, os_, env_seed),
                        )
                    )
    return specs


def with_policy_sensor(config: EvalConfig, cameras: tuple[str, ...] | None) -> EvalConfig:
    """``config`` with the evaluation envs' cloud sensor set to a policy's own ``cameras``
    (an explicit ``point_cloud_config`` in ``config.env_kwargs`` takes precedence)."""
    return replace(config, env_kwargs={**sensor_kwargs(cameras), **config.env_kwargs})


def make_seqgrasp_env(
    stage: int, env_id: str = "SeqGrasp-v0", horizon: int | None = None, **env_kwargs: Any
):
    """The default env factory: ``gymnasium.make(env_id, stage=..., max_episode_steps=horizon)``
    (``None`` keeps the registered horizon)."""

    return gymnasium.make(env_id, stage=stage, max_episode_steps=horizon, **env_kwargs)


def trial_options(spec: TrialSpec) -> dict[str, Any]:
    """The env's ``reset`` options of a trial."""
    options = {"stage": spec.stage, "opposition": spec.opposition}
    if spec.history:
        options["history"] = parse_sequence(spec.history)
    return options


def spec_id(spec: TrialSpec | dict) -> str:
    """A trial's identity as text (seed/stage/OS/trial/env seed/history): how cached rows and
    listed failures name their trial."""
    d = asdict(spec) if isinstance(spec, TrialSpec) else spec
    return f"{d['seed']}/{d['stage']}/{d['opposition']}/{d['trial']}/{d['env_seed']}/{d['history']}"
