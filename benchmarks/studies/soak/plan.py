"""Which episode is which: the (stage, OS) pairs, the action kinds and the seed of episode ``i``."""

from __future__ import annotations

from seqgrasp_env.bank import InitStateBank
from seqgrasp_env.state import starts_for_os

KINDS = ("uniform", "far", "walk")
OS_NAMES = ("f1", "f2", "f3", "f4")
FAR_SCALE = 10.0
WALK_SIGMA_FRAC = 0.02


def valid_pairs(bank_path: str | None = None) -> tuple[list[list], list[list]]:
    """(stage, OS) pairs the bank can start (stage 1: all four OS) and the ones it cannot."""
    bank = InitStateBank.load(bank_path)
    ok, missing = [], []
    for stage in (1, 2, 3):
        for os_ in OS_NAMES:
            if stage == 1 or starts_for_os(bank.for_stage(stage), os_):
                ok.append([stage, os_])
            else:
                missing.append([stage, os_])
    return ok, missing


def episode_plan(i: int, cfg: dict) -> tuple[int, str, str, int]:
    """(stage, OS, action kind, seed) of episode ``i`` under ``cfg`` (``pairs``, ``seed_base``)."""
    pairs = cfg["pairs"]
    stage, os_ = pairs[i % len(pairs)]
    kind = KINDS[(i // len(pairs)) % len(KINDS)]
    return stage, os_, kind, cfg["seed_base"] + i


def to_ranges(indices) -> list[list[int]]:
    """Sorted integers as [[first, last], ...] runs (compact JSON for 10,000 indices)."""
    out: list[list[int]] = []
    for i in sorted(indices):
        if out and i == out[-1][1] + 1:
            out[-1][1] = i
        else:
            out.append([i, i])
    return out


def from_ranges(ranges) -> set[int]:
    """The inverse of :func:`to_ranges`."""
    return {i for a, b in ranges for i in range(a, b + 1)}
