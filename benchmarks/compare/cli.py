"""``python -m benchmarks.compare``: paired comparisons, one subcommand per kind of pairing
(tyro subcommands, each from a config dataclass)::

    python -m benchmarks.compare trials runs/eval_modex_bc_feasible runs/eval_modex_feasible \\
        [--names MoDex-BC MoDex] [--out runs/some_table.md]
    python -m benchmarks.compare runs checkpoints/legacy/modex_cpu_56d12f1a4982_b4096.log.csv \\
        checkpoints/modex_cpu.log.csv --first 5 [--last 59]
    python -m benchmarks.compare rollouts --init checkpoints/modex_bc_cpu.safetensors \\
        --iterations 10 29 [--perturb 1e-3] --out runs/paired/base.json
    python -m benchmarks.compare log-vs-rollouts runs/dppo/log.csv runs/paired/base.json

``trials``: two evaluations of the same protocol, trial by trial
(:mod:`benchmarks.compare.trials`); ``runs``: two DPPO runs on the same rollout starts,
iteration by iteration (:mod:`benchmarks.compare.runs`); ``rollouts``: a policy rolled out on
a fine-tuning run's own starts, ``log-vs-rollouts``: that run's log against them
(:mod:`benchmarks.compare.rollouts`).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from benchmarks.compare.runs import compare_runs, read_dppo_log, to_markdown
from benchmarks.compare.trials import compare, markdown, read_outcomes
from modex_policies.evaluation.guards import check_writable
from seqgrasp_env.npzio import atomic_write_bytes

Pos = tyro.conf.Positional


@dataclass
class Trials:
    """Trial-by-trial comparison of two evaluations of the same protocol (each an evaluation
    folder or its episodes.csv; the two must hold exactly the same trials)."""

    a: Pos[Path]
    """Evaluation folder (or episodes.csv) A."""
    b: Pos[Path]
    """Evaluation folder (or episodes.csv) B."""
    names: tuple[str, str] = ("A", "B")
    """Names of A and B in the table."""
    out: Path | None = None
    """Also write the table here (markdown)."""

    def run(self) -> str:
        if self.out:
            check_writable(self.out, "file", "--out")
        table = markdown(compare(read_outcomes(self.a), read_outcomes(self.b)), *self.names)
        if self.out:
            atomic_write_bytes(self.out, table.encode())
        return table


@dataclass
class Runs:
    """Iteration-by-iteration comparison of two DPPO fine-tuning runs on the same rollout
    starts (each a run folder or its log.csv)."""

    a: Pos[Path]
    """Run folder or log.csv of the reference run (A)."""
    b: Pos[Path]
    """Run folder or log.csv of the compared run (B)."""
    first: int = 0
    """First iteration compared (e.g. the first actor iteration)."""
    last: int | None = None
    """Last iteration compared (default: the last shared)."""
    names: tuple[str, str] = ("A", "B")
    """Names of A and B in the table."""

    def run(self) -> str:
        res = compare_runs(read_dppo_log(self.a), read_dppo_log(self.b), self.first, self.last)
        return to_markdown(res, self.names)


@dataclass
class Rollouts:
    """A policy rolled out on the episode starts of given fine-tuning iterations (the same
    starts and chain noise as the run), written as a rollouts JSON."""

    init: Path
    """Policy checkpoint to roll out (a file or a shipped checkpoint's name)."""
    iterations: tuple[int, int]
    """FIRST LAST: the fine-tuning iterations whose starts are replayed."""
    out: Path
    """Rollouts JSON to write."""
    profile: str = "cpu"
    """The fine-tuning run's DPPO profile."""
    seed: int = 0
    """The fine-tuning run's seed."""
    n_envs: int | None = None
    """The fine-tuning run's n_envs (default: the profile's)."""
    perturb: float = 0.0
    """Add this times sign(N(0, 1)) to every fine-tuned parameter (0: none)."""
    perturb_seed: int = 0
    """Seed of the perturbation's signs."""
    unet_parts: tuple[str, ...] = ()
    """With --perturb: only these U-Net parts (default: all of it)."""

    def run(self) -> str:
        # Here, not at the top: the rollouts need torch and the DPPO trainer, the other
        # comparisons read CSV files only.
        from benchmarks.compare.rollouts import paired_rollouts, rates_of_rollouts

        check_writable(self.out, "file", "--out")  # before the rollouts, not after
        first, last = self.iterations
        rows = paired_rollouts(
            self.init, range(first, last + 1), self.profile, self.seed, self.n_envs,
            self.perturb, self.perturb_seed, unet_parts=tuple(self.unet_parts),
        )  # fmt: skip
        self.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.out, (json.dumps(rows) + "\n").encode())
        r = rates_of_rollouts(rows)
        return (
            f"{r['episodes']} episodes: success {r['all']:.1f} % (stage 1 {r['stage1']:.1f}, "
            f"stage 2 {r['stage2']:.1f}, stage 3 {r['stage3']:.1f}) -> {self.out}\n"
        )


@dataclass
class LogVsRollouts:
    """A fine-tuning run's log against paired rollouts of another policy on its starts."""

    log: Pos[Path]
    """The fine-tuning run's log.csv (or its folder)."""
    rollouts: Pos[Path]
    """Rollouts JSON written by the rollouts subcommand."""
    range: tuple[int, int] | None = None
    """FIRST LAST: only these iterations (default: every one both cover)."""

    def run(self) -> str:
        from benchmarks.compare.rollouts import compare_log_with_rollouts  # imports torch

        lo, hi = self.range or (None, None)
        return compare_log_with_rollouts(self.log, self.rollouts, lo, hi)


COMMANDS = {"trials": Trials, "runs": Runs, "rollouts": Rollouts, "log-vs-rollouts": LogVsRollouts}


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.extras.subcommand_cli_from_dict(
        COMMANDS, args=argv, prog="python -m benchmarks.compare"
    )
    try:
        text = cmd.run()
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(text, end="")
    return 0
