"""Opposition spaces (OS) and the grasp-history vector.

The single table that maps OS names to indicator vectors and to the Allegro joints they use
(docs/design.md "Opposition spaces"). Vector order is ``[thumb, index, middle, ring]``; the Allegro
joint order inside the 16 hand joints is the official one: index 0-3, middle 4-7, ring 8-11,
thumb 12-15 (MuJoCo Menagerie wonik_allegro/right_hand.xml).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from seqgrasp_env.spaces import HISTORY_DIM, MAX_STAGES, OS_DIM, SENTINEL

#: Finger names in OS-vector order.
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring")

#: Hand-joint indices (0..15, official Allegro order) of each finger.
FINGER_JOINTS: dict[str, tuple[int, ...]] = {
    "index": (0, 1, 2, 3),
    "middle": (4, 5, 6, 7),
    "ring": (8, 9, 10, 11),
    "thumb": (12, 13, 14, 15),
}

#: The four opposition spaces of the paper (docs/design.md "Opposition spaces").
OPPOSITION_SPACES: dict[str, tuple[int, int, int, int]] = {
    "f1": (1, 1, 0, 0),  # thumb against index (pinch), top-down
    "f2": (0, 1, 1, 0),  # index against middle (clamped between the fingers), top-down
    "f3": (0, 0, 1, 1),  # middle against ring (clamped between the fingers), top-down
    "f4": (0, 0, 0, 1),  # ring against the palm (ring curls the object into the palm), side
}


def os_names() -> list[str]:
    return list(OPPOSITION_SPACES)


def os_vector(opposition: str | Sequence[float] | np.ndarray) -> np.ndarray:
    """Return the (4,) float32 indicator vector of an OS given by name or by vector.

    Raises:
        ValueError: unknown name, or a vector that is not one of the four OSes.
    """
    if isinstance(opposition, str):
        if opposition not in OPPOSITION_SPACES:
            raise ValueError(f"unknown opposition space {opposition!r}; valid: {os_names()}")
        return np.asarray(OPPOSITION_SPACES[opposition], dtype=np.float32)
    return os_vector(os_name(opposition))


def os_name(opposition: str | Sequence[float] | np.ndarray) -> str:
    """Return the name (``'f1'``..``'f4'``) of an OS given by name or by (4,) vector."""
    if isinstance(opposition, str):
        os_vector(opposition)  # validates
        return opposition
    vec = np.asarray(opposition, dtype=np.float64).reshape(-1)
    if vec.shape != (OS_DIM,):
        raise ValueError(
            f"an opposition vector has shape ({OS_DIM},), got {np.asarray(opposition).shape}"
        )
    for name, ref in OPPOSITION_SPACES.items():
        if np.array_equal(vec, np.asarray(ref, dtype=np.float64)):
            return name
    raise ValueError(
        f"{vec.tolist()} is not an opposition space; valid: "
        + ", ".join(f"{k}={list(v)}" for k, v in OPPOSITION_SPACES.items())
    )


def history_vector(history: Sequence[str]) -> np.ndarray:
    """Encode the earlier grasps as h_{i-1}: (8,) float32, empty slots = [-1,-1,-1,-1].

    Stage 1: eight -1; stage 2: [f_a, -1 x4]; stage 3: [f_a, f_b] (docs/design.md "Grasp history").
    """
    history = list(history)
    if len(history) > MAX_STAGES - 1:
        raise ValueError(f"a grasp history holds at most {MAX_STAGES - 1} OSes, got {history}")
    if len(set(history)) != len(history):
        raise ValueError(f"an opposition space may not be reused in one sequence: {history}")
    h = np.full(HISTORY_DIM, SENTINEL, dtype=np.float32)
    for slot, name in enumerate(history):
        h[slot * OS_DIM : (slot + 1) * OS_DIM] = os_vector(name)
    return h


def os_fingers(opposition: str) -> list[str]:
    """Fingers (names) that take part in an OS."""
    vec = os_vector(opposition)
    return [f for f, on in zip(FINGERS, vec) if on > 0]


def busy_fingers(history: Sequence[str]) -> set[str]:
    """Fingers holding earlier objects."""
    return {f for name in history for f in os_fingers(name)}


def idle_fingers(opposition: str, history: Sequence[str]) -> list[str]:
    """Fingers neither in the current OS nor in the grasp history (penalised by r_ina)."""
    used = set(os_fingers(opposition)) | busy_fingers(history)
    return [f for f in FINGERS if f not in used]


def validate_new_os(opposition: str, history: Sequence[str]) -> None:
    """Raise ValueError if ``opposition`` was already used in this sequence."""
    os_vector(opposition)
    if opposition in history:
        remaining = [k for k in OPPOSITION_SPACES if k not in history]
        raise ValueError(
            f"opposition space {opposition!r} is already in the grasp history {list(history)}; "
            f"an OS may not be reused in one sequence; valid now: {remaining}"
        )
