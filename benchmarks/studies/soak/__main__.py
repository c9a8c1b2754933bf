"""The soak's command line (``python -m benchmarks.studies.soak``); see the package docstring."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

# Headless by default, set before mujoco is first imported (through seqgrasp_env below); the
# workers inherit it.
os.environ.setdefault("MUJOCO_GL", "egl")

import tyro  # noqa: E402

from benchmarks.studies.soak.plan import KINDS, valid_pairs  # noqa: E402
from benchmarks.studies.soak.report import markdown  # noqa: E402
from benchmarks.studies.soak.runner import Soak  # noqa: E402
from benchmarks.studies.soak.state import STATE_VERSION, SUMMARY, new_state  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Config:
    """Soak test of SeqGrasp-v0: many episodes of random and far-out-of-range actions."""

    episodes: int | None = None
    """Number of episodes (default 10,000; with --resume: the saved run's, a larger number
    extends it)."""
    workers: int = os.cpu_count() or 1
    """Worker processes (spawn), one env each."""
    seed_base: int = 2_000_000
    """Episode i resets with seed seed_base + i."""
    out: Path = Path("runs/soak")
    """Folder of the run's summary.json and memory.csv."""
    resume: bool = False
    """Continue the run saved in --out (the episodes not yet done)."""
    overwrite: bool = False
    """Start afresh even if --out holds a run."""
    table: bool = False
    """Print the markdown tables of --out/summary.json and exit."""
    warmup: int = 30
    """Worker episodes before the baseline RSS reading."""
    mem_every: int = 500
    """RSS reading every N worker episodes."""
    rss_max_mb: float = 50.0
    """Largest RSS growth of a worker after warm-up (MB) that passes."""
    rss_max_frac: float = 0.20
    """Largest RSS growth of a worker after warm-up (fraction) that passes."""
    chunk: int = 4
    """Episodes handed to a worker at a time."""
    progress_every: int = 500
    """A progress line (and a save) every N episodes."""
    save_every: float = 30.0
    """Seconds between saves."""
    max_tracebacks: int = 5
    """Crash tracebacks kept in summary.json."""


class Refused(Exception):
    """A command line that does not fit the saved run (exit status 2)."""


def resumed_state(args: Config, summary: Path) -> tuple[dict, Config]:
    """The saved state of ``--resume`` and the config with the saved run's memory settings."""
    if not summary.exists():
        raise Refused(f"--resume: {summary} does not exist")
    state = json.loads(summary.read_text())
    if state.get("version") != STATE_VERSION:
        raise Refused(f"{summary}: version {state.get('version')}, expected {STATE_VERSION}")
    saved = state["config"]["episodes"]
    if args.episodes is not None and args.episodes != saved:
        if args.episodes < saved:
            raise Refused(f"--resume: --episodes {args.episodes} is below the saved run's {saved}")
        print(f"--resume: extending the run to {args.episodes} episodes", flush=True)
        state["config"]["episodes"] = args.episodes
        state["complete"] = False
    # the saved run fixes the plan (seed base, pairs) and the memory bounds
    cfg = state["config"]
    return state, dataclasses.replace(args, warmup=cfg["warmup"], mem_every=cfg["mem_every"])


def fresh_state(args: Config, summary: Path) -> tuple[dict, Config]:
    """A new run's state (the bank's pairs) and the config with the default episode count."""
    if args.episodes is None:
        args = dataclasses.replace(args, episodes=10_000)
    if summary.exists() and not args.overwrite:
        raise Refused(
            f"{summary} exists: pass --resume to continue it or --overwrite to start afresh"
        )
    pairs, missing = valid_pairs()
    return new_state(args, pairs, missing), args


def finish(state: dict, out: Path) -> int:
    """Print the report and the verdict; the exit status (0 pass, 1 fail, 2 stopped early)."""
    v, cfg = state["verdict"], state["config"]
    print(markdown(state), end="")
    if not v["ok"]:
        print("FAIL: " + "; ".join(v["reasons"]), flush=True)
        return 1
    if not state["complete"]:
        print(
            f"stopped at {state['totals']['episodes']} of {cfg['episodes']} episodes; resume: "
            f"python -m benchmarks.studies.soak --resume --out {out}",
            flush=True,
        )
        return 2
    print("PASS", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Config, args=argv)
    out = args.out
    summary = out / SUMMARY
    if args.table:
        print(markdown(json.loads(summary.read_text())), end="")
        return 0
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # one thread per worker: the workers fill the cores
    try:
        state, args = (resumed_state if args.resume else fresh_state)(args, summary)
    except Refused as e:
        print(e, file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    cfg = state["config"]
    print(
        f"soak: {cfg['episodes']} episodes ({cfg['episodes'] - state['totals']['episodes']} to "
        f"go), {args.workers} workers, pairs {[f'{st}/{o}' for st, o in cfg['pairs']]}, "
        f"kinds {list(KINDS)}, seeds from {cfg['seed_base']}, out {out}",
        flush=True,
    )
    if cfg["pairs_without_start_state"]:
        print(f"no bank start state for {cfg['pairs_without_start_state']}: not cycled", flush=True)
    soak = Soak(args, state, out)
    if soak.pending:
        soak.run()
    return finish(state, out)


if __name__ == "__main__":
    sys.exit(main())
