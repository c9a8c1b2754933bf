"""One trial of the protocol: seed the policy, reset the env to the trial's start, roll out,
and the ``episodes.csv`` row of its outcome (or of why it could not run)."""

from __future__ import annotations

import random
from dataclasses import asdict
from typing import Any

import numpy as np

from modex_policies.evaluation.protocol import PolicyFactory, TrialSpec, trial_options
from seqgrasp_env.data.episode_files import format_sequence


def seed_everything(seed: int) -> None:
    """Seed torch, numpy and python's RNGs (a trial's policy RNG: its env seed)."""
    import torch  # here, not at the top: the protocol and its rows import no torch

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def run_trial(policy, env, spec: TrialSpec) -> dict[str, Any]:
    """Roll out one stage episode; success = ``info["is_success"]`` at the final step."""
    seed_everything(spec.env_seed)
    if getattr(policy, "requires_env", False):  # a privileged method reads the simulator
        policy.bind(env)
    policy.reset()
    try:
        obs, info = env.reset(seed=spec.env_seed, options=trial_options(spec))
    except ValueError as e:
        return invalid_row(spec, e)
    start_history = format_sequence(info.get("history", []))
    steps, table_steps, done = 0, 0, False
    try:
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            steps += 1
            table_steps += bool(info.get("hand_table", False))
            done = terminated or truncated
    except Exception as e:  # noqa: BLE001 - the protocol: a trial that raises is a listed failure
        # (the policy's or the env's error); the caller rebuilds the env (``crashed``).
        return {
            **invalid_row(spec, f"{type(e).__name__} at step {steps}: {e}"),
            "crashed": True,
            "steps": steps,
            "start_history": start_history,
        }
    # A policy may say how its trial went beyond success (SeqDiffuser: grasp vs planner failure).
    return outcome_row(
        spec, info, steps, note=str(getattr(policy, "trial_note", "")), hand_table_steps=table_steps
    )


def outcome_row(
    spec: TrialSpec,
    final_info: dict[str, Any],
    steps: int,
    note: str = "",
    hand_table_steps: int | None = None,
) -> dict[str, Any]:
    """One ``episodes.csv`` row: success is ``info["is_success"]`` at the trial's final step;
    ``note`` is the policy's ``trial_note`` (e.g. SeqDiffuser's planner failure), if any;
    ``hand_table_steps`` counts the steps with a hand-table contact (``info["hand_table"]``);
    ``start_history`` is the history the start state really had (``info["history"]``; under
    ``all`` the trial's ``history`` is "" and the env drew it)."""
    held = np.asarray(final_info.get("held", []), dtype=bool)
    return {
        **asdict(spec),
        "start_history": format_sequence(final_info.get("history", [])),
        "valid": True,
        "success": bool(final_info.get("is_success", False)),
        "os_respected": bool(final_info.get("os_respected", False)),
        "steps": steps,
        "error": "",
        "note": note,
        # What the failure breakdown of the benchmark tables reads (final step).
        # None (not NaN, which equals nothing) when an env does not report it.
        "target_dz": (
            None if final_info.get("target_dz") is None else float(final_info["target_dz"])
        ),
        "target_held": bool(final_info.get("target_held", False)),
        "held_all": bool(held.all()) if held.size else True,
        "hand_table_steps": hand_table_steps,
    }


def invalid_row(spec: TrialSpec, error: Exception | str) -> dict[str, Any]:
    """A trial that could not run: the env refused its reset options (e.g. no compatible start
    state), or the policy or the env raised mid-episode (``run_trial``). It counts as a failure
    in every rate and is listed; a strict protocol refuses to report it."""
    return {
        **asdict(spec),
        "start_history": "",
        "valid": False,
        "success": False,
        "os_respected": False,
        "steps": 0,
        "error": str(error),
        "note": "",
        "target_dz": None,
        "target_held": False,
        "held_all": False,
        "hand_table_steps": None,
    }


def apply_action_steps(policy, n_action_steps: int | None):
    """A test-time Ta on a built policy (``None``: unchanged); returns the policy.

    Raises:
        ValueError: a Ta for a policy that does not execute chunks, or one longer than its chunk.
    """
    from modex_policies.core.interface import ChunkedPolicy  # imports torch: only when set

    if n_action_steps is None:
        return policy
    if not isinstance(policy, ChunkedPolicy):
        raise ValueError(f"n_action_steps: {type(policy).__name__} does not execute action chunks")
    policy.set_action_steps(n_action_steps)
    return policy


def build_with_action_steps(policy_factory: PolicyFactory, n_action_steps: int):
    """``policy_factory()`` with a test-time Ta (module level: picklable for the workers)."""
    return apply_action_steps(policy_factory(), n_action_steps)


def apply_test_time(policy, test_time) -> Any:
    """``test_time`` ``(field, value)`` pairs set on a built policy's config; returns it.

    Raises:
        ValueError: a field the policy's class does not list in ``TEST_TIME_FIELDS`` (a field
            that shapes the network, or none at all), or a value its config refuses.
    """
    if not test_time:
        return policy
    allowed = tuple(getattr(type(policy), "TEST_TIME_FIELDS", ()))
    changes = dict(test_time)
    unknown = sorted(set(changes) - set(allowed))
    if unknown:
        raise ValueError(
            f"test-time fields {unknown}: {type(policy).__name__} sets only "
            f"{list(allowed) or 'none'} on a trained policy"
        )
    for name, value in changes.items():
        _check_setting_type(type(policy).__name__, name, getattr(policy.config, name), value)
    policy.config = policy.config.replace(**changes)  # the config's own checks run here
    return policy


def _check_setting_type(cls: str, name: str, current: Any, value: Any) -> None:
    """A test-time value of the field's own type (a bool for a bool: the string "False" would
    be truthy and change nothing without a word)."""
    if isinstance(current, bool):
        ok = isinstance(value, bool)
    elif isinstance(current, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(current, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    else:
        ok = isinstance(value, type(current))
    if not ok:
        raise ValueError(
            f"test-time {cls}.{name}: {value!r} is not a {type(current).__name__} "
            f"(the field holds {current!r})"
        )


def build_with_test_time(policy_factory: PolicyFactory, test_time) -> Any:
    """``policy_factory()`` with test-time fields (module level: picklable for the workers)."""
    return apply_test_time(policy_factory(), test_time)
