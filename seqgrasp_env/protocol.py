"""Which (grasp history, OS) pairs the evaluation protocol starts stages 2 and 3 from.

The MoDex paper initialises stage i "with 1 or 2 grasped objects from a randomly sampled
successful trajectory in the dataset" and does not say which (history, OS) pairs it drew. With
this hand many pairs cannot be completed at all (f3 and f4 both need the ring; f2 after f1 and
f3 finds index and middle busy), so the protocol has two named variants:

* ``feasible`` (the headline): for the evaluated OS, a history drawn uniformly from the fixed
  lists below, then a start state with exactly that history;
* ``all`` (the hard variant): any banked start state whose history lacks the OS.

The lists are fixed here, so that no hard sequence can be dropped later. Stage 2: every ordered
pair of distinct OSes except f3 -> f4 and f4 -> f3 (the ring twice). Stage 3: ten sequences in
which every OS is the third grasp of at least two.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from seqgrasp_env.opposition import OPPOSITION_SPACES, validate_new_os

PROTOCOLS = ("feasible", "all")

#: Stage-3 sequences (h_1, h_2, f_3) of the feasible protocol.
FEASIBLE_STAGE3: tuple[tuple[str, str, str], ...] = (
    ("f2", "f1", "f3"),
    ("f4", "f2", "f1"),
    ("f2", "f1", "f4"),
    ("f2", "f4", "f1"),
    ("f2", "f3", "f1"),
    ("f3", "f2", "f1"),
    ("f1", "f2", "f4"),
    ("f4", "f1", "f2"),
    ("f1", "f2", "f3"),
    ("f1", "f4", "f2"),
)
#: Stage-2 sequences (h_1, f_2): every ordered pair of distinct OSes but the ring twice.
FEASIBLE_STAGE2: tuple[tuple[str, str], ...] = tuple(
    (a, b)
    for a in OPPOSITION_SPACES
    for b in OPPOSITION_SPACES
    if a != b and {a, b} != {"f3", "f4"}
)


def feasible_histories(stage: int, opposition: str) -> list[tuple[str, ...]]:
    """The histories the feasible protocol draws from for ``opposition`` at ``stage``
    (stage 1: the empty history)."""
    validate_new_os(opposition, [])
    if stage == 1:
        return [()]
    table = {2: FEASIBLE_STAGE2, 3: FEASIBLE_STAGE3}.get(stage)
    if table is None:
        raise ValueError(f"stage must be 1, 2 or 3, got {stage!r}")
    return [seq[:-1] for seq in table if seq[-1] == opposition]


def draw_training_start(
    rng: np.random.Generator, stages: tuple[int, ...] = (1, 2, 3), starts: str = "feasible"
) -> dict[str, Any]:
    """Reset options of one RL training episode (MoDex's DPPO fine-tuning and the PPO baseline
    draw alike): stage uniform in ``stages``, OS uniform, and for stages 2/3 a history uniform
    among the feasible ones for that OS (``starts="feasible"``) or left to the env's bank draw
    (``"all"``: any banked history lacking the OS). The start state itself is drawn by the env
    from its bank (the training bank unless the env was built with another).
    """
    if starts not in PROTOCOLS:
        raise ValueError(f"starts must be one of {PROTOCOLS}, got {starts!r}")
    oses = list(OPPOSITION_SPACES)
    stage = int(stages[int(rng.integers(len(stages)))])
    opposition = oses[int(rng.integers(len(oses)))]
    options: dict[str, Any] = {"stage": stage, "opposition": opposition}
    if stage > 1 and starts == "feasible":
        histories = feasible_histories(stage, opposition)
        options["history"] = list(histories[int(rng.integers(len(histories)))])
    return options
