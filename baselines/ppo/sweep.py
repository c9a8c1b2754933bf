"""``python -m baselines.ppo.sweep``: the short exploration sweep of the PPO baseline (a
sensible log-std initialisation and entropy coefficient, from a short documented sweep).

    python -m baselines.ppo.sweep --out runs/ppo_sweep                 # run (resumes) + report
    python -m baselines.ppo.sweep --out runs/ppo_sweep --report-only

Each grid point is a ``python -m baselines.ppo.train`` run of ``--timesteps`` env steps (default
40 k, ~20 rollouts of 2048 steps) with training seed 100, outside the seeds of the real runs
(0, 1, 2), in ``OUT/lsi<log_std_init>_ent<ent_coef>/``; a killed sweep resumes where it stopped
(finished points are skipped, a started one resumes from its checkpoint).

Selection is on training rollouts only, never on evaluation seeds: the point with the highest
mean episode return (the dense r_base) over the second half of its rollouts; success rates are
reported beside it (from scratch they are ~0 this early, so return is the usable signal).
``OUT/sweep.md`` holds the table and the choice; ``OUT/sweep.json`` the numbers.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from baselines.ppo.train import LOG_FILE
from modex_policies.core.cli import parse
from modex_policies.core.csvlog import read_rows

#: (log_std_init, ent_coef): SB3's defaults are (0, 0); the grid is centred on (-1, 0). The cpu
#: profile takes the chosen point (-1.5, 0; docs/methods/ppo.md).
GRID: tuple[tuple[float, float], ...] = ((-1.0, 0.0), (-0.5, 0.0), (-1.5, 0.0), (-1.0, 0.005))
SWEEP_SEED = 100


def point_dir(out: Path, log_std: float, ent: float) -> Path:
    return out / f"lsi{log_std:g}_ent{ent:g}"


def run_point(out: Path, log_std: float, ent: float, timesteps: int) -> float:
    """Train one grid point (resuming); returns the wall seconds this call spent."""
    folder = point_dir(out, log_std, ent)
    done = folder / "done.json"
    if done.exists():
        if json.loads(done.read_text())["timesteps"] >= timesteps:
            return 0.0
        done.unlink()  # a bigger budget than the finished run's: continue it
    cmd = [
        sys.executable,
        "-m",
        "baselines.ppo.train",
        "--out",
        str(folder),
        "--timesteps",
        str(timesteps),
        "--seed",
        str(SWEEP_SEED),
        "--log-std-init",
        str(log_std),
        "--ent-coef",
        str(ent),
    ]
    cmd.append("--resume")  # continues a started point, starts a new one afresh
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    (folder / "wall.json").write_text(json.dumps({"wall_s": _wall(folder, 0.0) + wall}) + "\n")
    done.write_text(json.dumps({"timesteps": timesteps}) + "\n")
    return wall


def _wall(folder: Path, default: float) -> float:
    """Wall seconds the point's runs have taken so far (``wall.json``)."""
    path = folder / "wall.json"
    return json.loads(path.read_text())["wall_s"] if path.exists() else default


def summarize_point(folder: Path) -> dict[str, float] | None:
    rows = read_rows(folder / LOG_FILE)
    if not rows:
        return None
    late = rows[len(rows) // 2 :]
    num = lambda key, rs: float(np.nanmean([float(r[key]) for r in rs]))  # noqa: E731
    wall = _wall(folder, float("nan"))
    steps = float(rows[-1]["env_steps"])
    return {
        "env_steps": steps,
        "rollouts": len(rows),
        "return_late": num("return_mean", late),
        "return_first": float(rows[0]["return_mean"]),
        "success_late": num("success", late),
        **{f"success_stage{s}_late": num(f"success_stage{s}", late) for s in (1, 2, 3)},
        "os_respected_late": num("os_respected", late),
        "wall_s": wall,
        "steps_per_s": steps / wall if wall == wall and wall > 0 else float("nan"),
    }


def report(out: Path) -> dict:
    points = {}
    for log_std, ent in GRID:
        folder = point_dir(out, log_std, ent)
        s = summarize_point(folder) if (folder / "done.json").exists() else None
        if s is not None and s["return_late"] == s["return_late"]:  # finished, not NaN
            points[f"{log_std:g},{ent:g}"] = {"log_std_init": log_std, "ent_coef": ent, **s}
    best = max(points.values(), key=lambda p: p["return_late"]) if points else None
    lines = [
        "# PPO exploration sweep (training rollouts, seed 100)",
        "",
        "Selection: highest mean episode return over the second half of the rollouts.",
        "",
        "| log_std_init | ent_coef | env steps | return (first rollout) | return (late) | "
        "success % (late) | stage 1/2/3 % (late) | steps/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in points.values():
        mark = " **(chosen)**" if p is best else ""
        lines.append(
            f"| {p['log_std_init']:g}{mark} | {p['ent_coef']:g} | {p['env_steps']:.0f} | "
            f"{p['return_first']:.1f} | {p['return_late']:.1f} | {100 * p['success_late']:.1f} | "
            f"{100 * p['success_stage1_late']:.1f} / {100 * p['success_stage2_late']:.1f} / "
            f"{100 * p['success_stage3_late']:.1f} | {p['steps_per_s']:.0f} |"
        )
    (out / "sweep.md").write_text("\n".join(lines) + "\n")
    result = {"points": points, "chosen": best}
    (out / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
    print("\n".join(lines))
    return result


@dataclass
class SweepArgs:
    """``python -m baselines.ppo.sweep``: the PPO exploration sweep."""

    out: Path = Path("runs/ppo_sweep")
    """Sweep folder (one sub-folder per grid point)."""
    timesteps: int = 40_000
    """Env steps per grid point."""
    report_only: bool = False
    """Write the report from the finished points; train nothing."""


def main(argv: list[str] | None = None) -> int:
    args = parse(SweepArgs, argv, "python -m baselines.ppo.sweep", __doc__)
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        for log_std, ent in GRID:
            run_point(args.out, log_std, ent, args.timesteps)
    report(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
