"""The full-sequence runner: a policy through whole 3-object episodes of SeqGrasp-Sequence-v0
(stage 1 -> 2 -> 3, sequential spawn), the benchmark beside Table 1.

Trial ``t`` of evaluation seed ``s`` plays the feasible sequence ``FEASIBLE_STAGE3[t % 10]``
(so 20 trials per seed cover each of the ten sequences twice) with env seed
``FULL_SEQUENCE_START_SEED + 1000 s + t``: a range of its own, outside the stage-wise
evaluation seeds (100000 ..), the expert collections (2**20 .. 2**31) and every RL training
range (2**33 ..). The policy is reset (and re-bound, for privileged methods) at every stage
hand-over (:func:`seqgrasp_env.sequence.run_sequence`). A row records how many objects were
grasped and handed over (0..3) and why the episode ended (``error`` when the env refused the
reset; the row then counts as a failure). The trials run on local worker processes
(the harness's ``--backend ray`` applies to the stage trials only).

Used by ``python -m benchmarks.tables`` (``--sequences N`` per seed; the table
``full_sequence.{md,csv}``), the selection benchmark and the README video; the trials run on
the stage runners' worker pool (:func:`~modex_policies.evaluation.runners.map_on_workers`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-Sequence-v0)
from modex_policies.evaluation.runners import map_on_workers
from modex_policies.evaluation.stats import stage_stats
from modex_policies.evaluation.trial import seed_everything
from seqgrasp_env.protocol import FEASIBLE_STAGE3
from seqgrasp_env.sequence import run_sequence

#: First env seed of the full-sequence trials (module docstring).
FULL_SEQUENCE_START_SEED = 300_000


@dataclass(frozen=True)
class SequenceSpec:
    """One full-sequence trial: evaluation seed, trial index, env seed, OS sequence and, when
    the targets are chosen in advance (the selection benchmark), the targets in grasp order."""

    seed: int
    trial: int
    env_seed: int
    sequence: str  # "f2>f1>f3"
    targets: str = ""  # "sphere_s>box_m>cylinder_l"; "" = drawn per stage by the env


def sequence_specs(
    seeds, trials_per_seed: int, start_seed: int = FULL_SEQUENCE_START_SEED
) -> list[SequenceSpec]:
    if not 1 <= trials_per_seed <= 1000:
        raise ValueError(
            f"trials per seed must be in 1..1000 (the seed block), got {trials_per_seed}"
        )
    return [
        SequenceSpec(
            s, t, start_seed + 1000 * s + t, ">".join(FEASIBLE_STAGE3[t % len(FEASIBLE_STAGE3)])
        )
        for s in seeds
        for t in range(trials_per_seed)
    ]


def sequence_spec_id(spec: SequenceSpec | dict) -> str:
    d = asdict(spec) if isinstance(spec, SequenceSpec) else spec
    base = f"seq/{d['seed']}/{d['trial']}/{d['env_seed']}/{d['sequence']}"
    return f"{base}/{d['targets']}" if d.get("targets") else base  # old ids unchanged


_WORKER: dict[str, Any] = {}


def _init_worker(
    policy_factory: Callable[[], Any], torch_threads: int, env_kwargs: dict[str, Any] | None = None
) -> None:
    import torch  # here, not at the top: the harness's parent process needs no torch

    torch.set_num_threads(torch_threads)
    _WORKER.clear()
    _WORKER.update(policy=policy_factory(), env_kwargs=dict(env_kwargs or {}))
    _WORKER["env"] = _new_env()


def _new_env():
    return gym.make("SeqGrasp-Sequence-v0", **_WORKER["env_kwargs"])


def _close_worker() -> None:
    if "env" in _WORKER:
        _WORKER["env"].close()
    _WORKER.clear()


def run_sequence_trial(spec: SequenceSpec) -> dict[str, Any]:
    """One full-sequence trial in this worker (policy RNG seeded by the env seed)."""
    seed_everything(spec.env_seed)
    try:
        options: dict[str, Any] = {"sequence": spec.sequence.split(">")}
        if spec.targets:
            options["objects"] = spec.targets.split(">")
        r = run_sequence(_WORKER["env"], _WORKER["policy"], seed=spec.env_seed, options=options)
    except Exception as e:  # noqa: BLE001 - a refused reset, or the policy or env raising:
        # a listed failure like the stage trials'; the env's state is suspect, so rebuild it
        _WORKER["env"].close()
        _WORKER["env"] = _new_env()
        return {
            **asdict(spec),
            "valid": False,
            "stages_completed": 0,
            "success": False,
            "end_reason": "error",
            "steps": 0,
            "objects": "",
            "error": f"{type(e).__name__}: {e}",
        }
    return {
        **asdict(spec),
        "valid": True,
        "stages_completed": r["stages_completed"],
        "success": r["success"],
        "end_reason": r["end_reason"],
        "steps": r["steps"],
        "objects": ">".join(str(o) for o in r["objects"]),
        "error": "",
    }


def run_sequence_trials(
    policy_factory: Callable[[], Any],
    specs: list[SequenceSpec],
    workers: int,
    on_row: Callable[[dict], None],
    torch_threads: int = 1,
    env_kwargs: dict[str, Any] | None = None,
) -> None:
    """Every spec on ``workers`` processes (in this process for <= 1), ``on_row`` per result;
    ``env_kwargs`` go to ``gym.make("SeqGrasp-Sequence-v0")`` (e.g. ``scene="clutter"``)."""
    map_on_workers(
        _init_worker,
        (policy_factory, torch_threads, env_kwargs),
        run_sequence_trial,
        specs,
        workers,
        on_row,
        _close_worker,
    )


def held_stats(rows: list[dict[str, Any]], seeds, k: int) -> dict[str, float]:
    """% of trials that ended with at least ``k`` objects grasped and handed over: mean and std
    over seeds, and the pooled Wilson 95 % interval (:func:`stage_stats` on that hit)."""
    hits = [{"seed": r["seed"], "stage": 0, "success": r["stages_completed"] >= k} for r in rows]
    return stage_stats(hits, 0, seeds)
