"""The reset options of SeqGrasp-v0, checked before the env changes anything.

``reset(options=...)`` keys: ``stage`` (1..3), ``opposition`` (OS name or (4,) vector),
``object`` (target name), ``init_state`` (:class:`~seqgrasp_env.state.StageState` or its dict),
``history`` (OS names of the earlier grasps: the bank draws a start state with exactly it),
``waiting`` (clutter: objects waiting on the table) and ``table_state`` (poses and velocities
that continue a clutter scene). :func:`parse_reset_options` checks every one's type and value
without touching any state, so a refused reset leaves the previous episode running.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from seqgrasp_env.opposition import os_name, validate_new_os
from seqgrasp_env.spaces import MAX_STAGES
from seqgrasp_env.state import StageState
from seqgrasp_env.task import check_object_poses
from seqgrasp_env.validation import (
    check_int,
    check_mapping,
    check_name_list,
    check_numeric_array,
    check_real_dtype,
    check_sequence,
)

KNOWN_OPTIONS = ("stage", "opposition", "object", "init_state", "history", "waiting", "table_state")


@dataclass(frozen=True)
class ResetChoice:
    """What the options fix for the next episode (``None``: drawn at the reset)."""

    stage: int
    opposition: str | None
    object: str | None
    init_state: StageState | None
    history: tuple[str, ...] | None
    waiting: list[str]
    table_state: dict | None


def check_stage(stage: Any, name: str = "stage") -> int:
    """A stage number: an int (not a bool, not ``2.0``) in 1..MAX_STAGES."""
    return check_int(stage, name, 1, MAX_STAGES)


def check_opposition(value: Any, name: str = "opposition") -> str:
    """An OS given by name or by its (4,) indicator vector -> its name."""
    if isinstance(value, str):
        return os_name(value)
    check_real_dtype(np.asarray(value), name)
    return os_name(value)


def parse_reset_options(options: Any, defaults: ResetChoice, object_name) -> ResetChoice:
    """The checked options, the env's ``defaults`` filling in the stage, OS and object.

    ``object_name`` maps a name to the model's canonical object name (raising ``ValueError``
    for an object the model lacks)."""
    options = check_mapping(options, "reset options")
    unknown = set(options) - set(KNOWN_OPTIONS)
    if unknown:
        raise ValueError(
            f"unknown reset options {sorted(unknown, key=repr)}; valid: {sorted(KNOWN_OPTIONS)}"
        )
    init_state = _init_state(options.get("init_state"))
    default_stage = init_state.stage if init_state is not None else defaults.stage
    stage = check_stage(options.get("stage", default_stage))
    if init_state is not None and init_state.stage != stage:
        raise ValueError(f"init_state starts stage {init_state.stage}, but stage={stage}")
    opposition = options.get("opposition", defaults.opposition)
    opposition = None if opposition is None else check_opposition(opposition)
    if opposition is not None and init_state is not None:
        validate_new_os(opposition, init_state.history)
    obj = options.get("object", defaults.object)
    obj = None if obj is None else object_name(_name(obj, "object"))
    history = _history(options.get("history"), stage, opposition, init_state)
    waiting = [object_name(o) for o in check_name_list(options.get("waiting", ()), "waiting")]
    if stage + len(waiting) > MAX_STAGES:
        raise ValueError(
            f"stage {stage} leaves room for {MAX_STAGES - stage} waiting objects, got {waiting}"
        )
    table_state = options.get("table_state")
    if table_state is not None:
        table_state = check_table_state(table_state, obj, waiting)
    return ResetChoice(stage, opposition, obj, init_state, history, waiting, table_state)


def _name(value: Any, name: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a name (str), got {type(value).__name__}")
    return value


def _init_state(init_state: Any) -> StageState | None:
    if init_state is None or isinstance(init_state, StageState):
        return init_state
    return StageState.from_dict(init_state)


def _history(
    history: Any, stage: int, opposition: str | None, init_state: StageState | None
) -> tuple[str, ...] | None:
    """The ``history`` option: the OS names of the stage's earlier grasps, in order."""
    if history is None:
        return None
    history = tuple(
        check_opposition(h, "history entry") for h in check_sequence(history, "history")
    )
    if init_state is not None:
        raise ValueError(
            "reset options 'history' and 'init_state' exclude each other: "
            "the init_state brings its own history"
        )
    if len(history) != stage - 1:
        raise ValueError(
            f"history {list(history)} has {len(history)} grasps; stage "
            f"{stage} starts after {stage - 1}"
        )
    for k, h in enumerate(history):
        validate_new_os(h, history[:k])
    if opposition is not None:
        validate_new_os(opposition, history)
    return history


def check_table_state(table_state: Any, obj: str | None, waiting: list[str]) -> dict:
    """The ``table_state`` option: finite poses (K, 7) inside the workspace with unit
    quaternions and finite velocities (K, 6) of the target and the waiting objects (and, if
    it names them, the same objects)."""
    table_state = check_mapping(table_state, "table_state")
    if obj is None:
        raise ValueError(
            "reset option 'table_state' continues a clutter scene: name the "
            "target with 'object' (the first of its objects)"
        )
    missing = {"object_qpos", "object_qvel"} - set(table_state)
    if missing:
        raise ValueError(f"table_state lacks {sorted(missing)}")
    k = 1 + len(waiting)
    qpos = check_real_dtype(np.asarray(table_state["object_qpos"]), "table_state object_qpos")
    qvel = check_real_dtype(np.asarray(table_state["object_qvel"]), "table_state object_qvel")
    if qpos.shape != (k, 7) or qvel.shape != (k, 6):
        raise ValueError(
            f"table_state needs object_qpos ({k}, 7) and object_qvel ({k}, 6) "
            f"for the target and the waiting objects, got {qpos.shape} and "
            f"{qvel.shape}"
        )
    qpos = check_numeric_array(qpos, "table_state object_qpos", (k, 7))
    qvel = check_numeric_array(qvel, "table_state object_qvel", (k, 6))
    named = table_state.get("objects")
    if named is not None and list(named) != [obj, *waiting]:
        raise ValueError(
            f"table_state is of the objects {list(named)}, but the reset names "
            f"target {obj!r} and waiting {waiting}"
        )
    check_object_poses(qpos, "table_state object_qpos")
    return {"object_qpos": qpos, "object_qvel": qvel}
