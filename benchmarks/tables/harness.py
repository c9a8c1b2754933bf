"""One method through the cached evaluation: its stage trials under a protocol, its full
sequences, and the strict profile's refusal of a method with trials that could not run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.tables.methods import (
    CLUTTER_METHODS,
)
from modex_policies.core.registry import get_method
from modex_policies.core.sensor import checkpoint_sensor, sensor_kwargs
from modex_policies.evaluation.cache import (
    MethodResult,
    cached_evaluation,
    package_context,
    run_context,
)
from modex_policies.evaluation.protocol import (
    EvalConfig,
    spec_id,
    trial_specs,
    with_policy_sensor,
)
from modex_policies.evaluation.runners import EvalRunner
from modex_policies.evaluation.sequences import (
    run_sequence_trials,
    sequence_spec_id,
    sequence_specs,
)
from seqgrasp_env.sequence import DEFAULT_HOLD_STEPS


def evaluate_method(
    method: str,
    checkpoint: Path | None,
    cfg: EvalConfig,
    cache_dir: Path,
    log=print,
    name: str = "",
    title: str = "",
) -> MethodResult:
    """Every trial of ``cfg`` for one method, from the cache where present (``name`` and
    ``title`` label a Table 2 variant; by default the method's). The envs render clouds with
    the checkpoint's own cameras (part of the cache key through ``env_kwargs``)."""
    cfg = with_policy_sensor(cfg, checkpoint_sensor(checkpoint))

    def run(factory, todo, on_row):
        EvalRunner(cfg).run_specs(factory, todo, on_trial=on_row, desc=f"{method} {cfg.protocol}")

    result = cached_evaluation(
        method,
        checkpoint,
        cfg.protocol,
        run_context(cfg),
        trial_specs(cfg),
        spec_id,
        run,
        cache_dir,
        log,
        name,
        title,
    )
    result.test_time = dict(cfg.test_time)  # a labelled variant's settings, for its record
    return result


def evaluate_sequences(
    method: str,
    checkpoint: Path | None,
    seeds,
    per_seed: int,
    workers: int,
    cache_dir: Path,
    log=print,
    scene: str = "sequential",
) -> MethodResult:
    """The method's full-sequence trials (SeqGrasp-Sequence-v0 in ``scene`` mode), cached like
    Table 1's. In clutter mode only :data:`CLUTTER_METHODS` run (the others read a cloud that
    never held other objects in training): the rest are marked as not evaluated."""

    if scene == "clutter" and method not in CLUTTER_METHODS:
        return MethodResult(
            method,
            get_method(method).title,
            None if checkpoint is None else str(checkpoint),
            status="not evaluated",
            error="trained on clouds of the target and held objects only; "
            "evaluated in sequential-spawn mode",
        )
    env_kwargs = {
        **({} if scene == "sequential" else {"scene": scene}),
        **sensor_kwargs(checkpoint_sensor(checkpoint)),
    }  # the policy's own cameras
    context = {
        **package_context(),
        "kind": "seq" if scene == "sequential" else f"seq-{scene}",
        "env_id": "SeqGrasp-Sequence-v0",
        "hold_steps": DEFAULT_HOLD_STEPS,
        "env_kwargs": {k: str(v) for k, v in env_kwargs.items()},
    }

    def run(factory, todo, on_row):
        run_sequence_trials(factory, todo, workers, on_row, env_kwargs=env_kwargs)

    what = "full sequence" if scene == "sequential" else f"full sequence ({scene})"
    return cached_evaluation(
        method,
        checkpoint,
        what,
        context,
        sequence_specs(seeds, per_seed),
        sequence_spec_id,
        run,
        cache_dir,
        log,
    )


def invalid_rows(result: MethodResult) -> list[dict[str, Any]]:
    return [x for x in result.rows if not x.get("valid", True)]


def refuse_if_invalid(result: MethodResult, strict: bool) -> MethodResult:
    """Under a strict profile, a method with trials that could not run is *refused*: no rate
    is reported for it (its rows stay in ``episodes.csv`` and the trials are listed in the
    failure file); otherwise those trials count as failures and are listed."""
    bad = invalid_rows(result)
    if strict and result.status == "ok" and bad:
        result.status = "refused"
        result.error = (
            f"{len(bad)} of {len(result.rows)} trials could not run; the strict "
            "profile reports no rate that includes them (listed in the failure file)"
        )
    return result
