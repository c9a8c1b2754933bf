"""Automatic OS and grasp-order selection for the whole three-object task.

Given the objects on the table (their kinds and sizes estimated from point clouds,
:mod:`modex_policies.selection.perception`) and the grasp history, a selector returns a *plan*:
the order in which to grasp the remaining objects and the OS of each grasp.

Feasibility is the hand's: an OS is never used twice, and no finger surface may be needed twice
(the ring cannot both clamp against the middle finger (f3) and curl into the palm (f4); f2 cannot
spread index and middle apart once f1 holds with the index and f3 with the middle). These
conflicts are exactly the protocol's fixed lists (:data:`seqgrasp_env.protocol.FEASIBLE_STAGE2`,
:data:`~seqgrasp_env.protocol.FEASIBLE_STAGE3`): every OS choice a selector makes extends the
history to a prefix of a feasible three-grasp sequence, so a full plan always exists.

Three selectors, one interface (``plan(candidates, history) -> Plan``):

* :class:`RateSelector` (the selector): maximises the estimated probability that every
  remaining grasp succeeds, the product over the plan's stages of p(success | stage, history,
  OS, object), estimated from measured success counts (:class:`SuccessRates`, fit on the expert
  collections: training-side data only) with shrinkage from the object to its kind to the
  (history, OS) pair when counts are thin;
* :class:`RandomSelector`: a uniformly random valid plan (order and feasible OS sequence);
* :class:`FixedSequenceSelector`: one OS sequence for every episode, objects in the order given
  (the best fixed sequence is the one with the highest product of (history, OS) rates:
  :meth:`SuccessRates.best_fixed_sequence`).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from seqgrasp_env.npzio import atomic_write_bytes
from seqgrasp_env.objects import get_object
from seqgrasp_env.opposition import OPPOSITION_SPACES, validate_new_os
from seqgrasp_env.protocol import FEASIBLE_STAGE3
from seqgrasp_env.spaces import MAX_STAGES

#: The rates fit on the expert collections of manifest a858a4d7166e, shipped so the selector
#: runs without the dataset (regenerate: ``python -m modex_policies.selection.fit --dataset
#: data/demos``).
DEFAULT_RATES_PATH = Path(__file__).with_name("expert_rates.json")
RATES_FORMAT = 1
#: Pseudo-counts of the shrinkage (object -> kind -> (history, OS) -> 1/2).
PRIOR_STRENGTH = 4.0


def _seq_key(history: Sequence[str], opposition: str) -> str:
    return "->".join([*history, opposition])


def feasible_next(history: Sequence[str]) -> list[str]:
    """OSes that extend ``history`` to a prefix of a feasible three-grasp sequence."""
    history = tuple(history)
    if len(history) >= MAX_STAGES:
        return []
    return [
        o
        for o in OPPOSITION_SPACES
        if any(seq[: len(history) + 1] == (*history, o) for seq in FEASIBLE_STAGE3)
    ]


def is_feasible(history: Sequence[str], opposition: str) -> bool:
    return opposition in feasible_next(history)


def feasible_completions(history: Sequence[str]) -> list[tuple[str, ...]]:
    """The OS sequences that complete ``history`` to one of the feasible three-grasp sequences."""
    history = tuple(history)
    return [seq[len(history) :] for seq in FEASIBLE_STAGE3 if seq[: len(history)] == history]


@dataclass(frozen=True)
class Plan:
    """Grasp the candidates in ``order`` (indices into the candidate list) with ``sequence``
    (one OS per grasp); ``score`` is the selector's estimated success probability (NaN for
    selectors that do not estimate one)."""

    order: tuple[int, ...]
    sequence: tuple[str, ...]
    score: float = float("nan")


class SuccessRates:
    """Measured success counts per (stage, history, OS, object), with shrinkage.

    ``counts[key] = [successes, trials]`` with keys ``"<seq>|<object>"``, ``"<seq>|kind:<k>"``
    and ``"<seq>"`` (``<seq>`` = history and OS, ``"f2->f1"``; the stage is its length)."""

    def __init__(
        self, counts: dict[str, list[int]], kinds: dict[str, str], source: str = "<memory>"
    ):
        bad = {k: v for k, v in counts.items() if len(v) != 2 or not 0 <= int(v[0]) <= int(v[1])}
        if bad:
            raise ValueError(
                f"success counts must be [successes, trials] with 0 <= successes <= "
                f"trials; {source} has {dict(list(bad.items())[:3])}"
            )
        self.counts = {k: [int(v[0]), int(v[1])] for k, v in counts.items()}
        self.kinds = dict(kinds)
        self.source = source

    @classmethod
    def from_records(
        cls, records: Iterable[tuple[Sequence[str], str, str, bool]], source: str = "<memory>"
    ) -> SuccessRates:
        """From ``(history, opposition, object, success)`` records."""

        counts: dict[str, list[int]] = {}
        kinds: dict[str, str] = {}
        for history, opposition, obj, success in records:
            kind = get_object(obj).kind
            kinds[obj] = kind
            seq = _seq_key(history, opposition)
            for key in (seq, f"{seq}|kind:{kind}", f"{seq}|{obj}"):
                c = counts.setdefault(key, [0, 0])
                c[0] += int(bool(success))
                c[1] += 1
        return cls(counts, kinds, source)

    def _shrunk(self, key: str, prior: float) -> float:
        s, n = self.counts.get(key, (0, 0))
        return (s + PRIOR_STRENGTH * prior) / (n + PRIOR_STRENGTH)

    def rate(self, history: Sequence[str], opposition: str, obj: str | None = None) -> float:
        """Estimated success of grasping ``obj`` with ``opposition`` after ``history``: the
        object's rate shrunk to its kind's, shrunk to the pair's, shrunk to 1/2."""
        seq = _seq_key(history, opposition)
        p = self._shrunk(seq, 0.5)
        if obj is None:
            return p
        kind = self.kinds.get(obj)
        if kind is None:
            kind = get_object(obj).kind
        p = self._shrunk(f"{seq}|kind:{kind}", p)
        return self._shrunk(f"{seq}|{obj}", p)

    def sequence_rate(
        self,
        sequence: Sequence[str],
        objects: Sequence[str | None] | None = None,
        history: Sequence[str] = (),
    ) -> float:
        """Product of the stage rates of ``sequence`` after ``history``."""
        objects = list(objects) if objects is not None else [None] * len(sequence)
        hist, p = list(history), 1.0
        for o, obj in zip(sequence, objects):
            p *= self.rate(hist, o, obj)
            hist.append(o)
        return p

    def best_fixed_sequence(self) -> tuple[str, ...]:
        """The feasible sequence with the highest product of (history, OS) rates."""
        return max(FEASIBLE_STAGE3, key=lambda s: (self.sequence_rate(s), s))

    def to_json(self) -> str:
        return (
            json.dumps(
                {
                    "format": RATES_FORMAT,
                    "kind": "SeqGrasp success rates",
                    "source": self.source,
                    "kinds": self.kinds,
                    "counts": dict(sorted(self.counts.items())),
                },
                indent=1,
            )
            + "\n"
        )

    def save(self, path: str | Path) -> None:

        atomic_write_bytes(path, self.to_json().encode())

    @classmethod
    def load(cls, path: str | Path | None = None) -> SuccessRates:
        path = Path(path) if path is not None else DEFAULT_RATES_PATH
        if not path.exists():
            raise FileNotFoundError(
                f"success-rate file {path} not found; build one with "
                "python -m modex_policies.selection.fit --dataset data/demos"
            )
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path} is not a success-rate file (corrupt JSON: {e})") from e
        if not isinstance(d, dict) or d.get("kind") != "SeqGrasp success rates":
            raise ValueError(f"{path} is not a SeqGrasp success-rate file")
        if d.get("format") != RATES_FORMAT:
            raise ValueError(
                f"{path} has format {d.get('format')!r}; this version reads {RATES_FORMAT}"
            )
        missing = {"counts", "kinds"} - set(d)
        if missing:
            raise ValueError(f"{path} lacks {sorted(missing)}: not a complete success-rate file")
        try:
            return cls(d["counts"], d["kinds"], d.get("source", str(path)))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path} is a damaged success-rate file: {e}") from e


def _check_candidates(candidates: Sequence[Any], history: Sequence[str]) -> None:

    history = list(history)
    for k, o in enumerate(history):
        validate_new_os(o, history[:k])
    if len(history) >= MAX_STAGES:
        raise ValueError(f"the history {history} already holds {MAX_STAGES} grasps")
    if not feasible_completions(history):
        raise ValueError(
            f"the history {history} is not a prefix of a feasible sequence; "
            f"feasible: {['->'.join(s) for s in FEASIBLE_STAGE3]}"
        )
    need = MAX_STAGES - len(history)
    if len(candidates) < need:
        raise ValueError(
            f"{need} grasps remain after {history} but only {len(candidates)} "
            "candidate objects were given"
        )


def _name(candidate: Any) -> str | None:
    """A candidate is an :class:`ObjectEstimate`, a catalogue name, or None (unknown)."""
    if candidate is None or isinstance(candidate, str):
        return candidate
    return candidate.name


class RateSelector:
    """The plan with the highest estimated success probability (module docstring); ties go to
    the first in (object order, sequence) enumeration order, so it is deterministic."""

    name = "selector"

    def __init__(self, rates: SuccessRates | None = None):
        self.rates = rates if rates is not None else SuccessRates.load()

    def plan(self, candidates: Sequence[Any], history: Sequence[str] = ()) -> Plan:
        _check_candidates(candidates, history)
        need = MAX_STAGES - len(history)
        names = [_name(c) for c in candidates]
        best: Plan | None = None
        for order in itertools.permutations(range(len(candidates)), need):
            for seq in feasible_completions(history):
                p = self.rates.sequence_rate(seq, [names[i] for i in order], history)
                if best is None or p > best.score + 1e-12:
                    best = Plan(tuple(order), tuple(seq), p)
        assert best is not None
        return best


class RandomSelector:
    """A uniformly random valid plan: a random order of the candidates and a feasible OS
    sequence drawn uniformly among the completions of the history."""

    name = "random"

    def __init__(self, seed: int | np.random.Generator = 0):
        self.rng = np.random.default_rng(seed)

    def plan(self, candidates: Sequence[Any], history: Sequence[str] = ()) -> Plan:
        _check_candidates(candidates, history)
        need = MAX_STAGES - len(history)
        order = tuple(int(i) for i in self.rng.permutation(len(candidates))[:need])
        completions = feasible_completions(history)
        return Plan(order, tuple(completions[int(self.rng.integers(len(completions)))]))


class FixedSequenceSelector:
    """The same OS sequence every episode, the candidates in the order given."""

    name = "fixed"

    def __init__(self, sequence: Sequence[str]):
        sequence = tuple(sequence)
        if sequence not in FEASIBLE_STAGE3:
            raise ValueError(
                f"{'->'.join(sequence)} is not a feasible sequence; feasible: "
                f"{['->'.join(s) for s in FEASIBLE_STAGE3]}"
            )
        self.sequence = sequence

    def plan(self, candidates: Sequence[Any], history: Sequence[str] = ()) -> Plan:
        _check_candidates(candidates, history)
        history = tuple(history)
        if self.sequence[: len(history)] != history:
            raise ValueError(
                f"the history {list(history)} does not start the fixed sequence "
                f"{'->'.join(self.sequence)}"
            )
        need = MAX_STAGES - len(history)
        return Plan(tuple(range(need)), self.sequence[len(history) :])
