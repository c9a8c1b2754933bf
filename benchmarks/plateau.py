"""``python -m benchmarks.plateau``: train a behaviour-cloning method until its success on
development trials stops improving.

Usage::

    python -m benchmarks.plateau --method bc-rnn --dataset data/demos --out runs/bc_rnn_seed0
    python -m benchmarks.plateau ... --resume       # after a kill: continues exactly

Every ``--every`` optimiser steps (2000) the run's policy is evaluated on development trials
(``--split development``: the training bank and env seeds from 200000, never the evaluation
seeds; 20 trials per OS and stage, one seed: 240 trials). Training ends at the first of:

* a plateau: ``--patience`` (3) evaluations in a row fail to beat the best success by more than
  the best's standard error, sqrt(p (1 - p) / n) (about 3 points at 240 trials); while no
  evaluation has succeeded at all there is no plateau (a run that has not started to succeed is
  not converged), so only the cap or the step count ends such a run;
* the cap: ``--cap-hours`` (6) of training wall time (evaluations not counted);
* the step count ``--max-steps`` (robomimic's 200000 for BC-RNN, whose learning rate is
  constant; a method with a decaying schedule, MoDex-BC's cosine, decays over ``--max-steps``).

``plateau.json`` says which ended it and names the file to ship by the rule fixed before any
evaluation-seed run: the policy of the development evaluation with the highest success
(``best.safetensors``, at ``ship_step``; the earliest of equals); a second training seed is trained
for the same number of steps with the plain training command. ``dev_curve.csv`` holds every
evaluation (step, success per stage, standard error, training wall time), ``dev/step_<k>/`` each
evaluation's report.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

from baselines.bc_rnn.config import get_profile as bc_rnn_profile
from modex_policies.core.csvlog import append_row, read_rows, rewind
from modex_policies.core.training import POLICY_FILE, BCTrainer
from modex_policies.evaluation import cli as evaluate_cli
from modex_policies.evaluation.results import read_metrics
from modex_policies.modex.config import get_profile as modex_profile
from modex_policies.modex.train import load_training_episodes
from seqgrasp_env.npzio import atomic_write_bytes

PROFILES = {"bc-rnn": bc_rnn_profile, "modex-bc": modex_profile}
CURVE_FILE, RESULT_FILE, BEST_FILE = "dev_curve.csv", "plateau.json", "best.safetensors"
CURVE_FIELDS = ("step", "success", "stderr", "n", "stage1", "stage2", "stage3", "train_s")


@dataclass
class PlateauCommand:
    """Train a behaviour-cloning method until its success on development trials stops
    improving (or a wall-time cap), and name the file to ship."""

    out: Path
    """Run folder (the trainer's state, log and policy; dev_curve.csv, dev/, plateau.json)."""
    method: Literal["bc-rnn", "modex-bc"] = "bc-rnn"
    """The method to train."""
    profile: str = "cpu"
    """The method's config profile."""
    dataset: str | None = None
    """Collection folder (data/demos), Minari id or root; or --synthetic."""
    synthetic: bool = False
    """Train on synthetic episodes (tests)."""
    seed: int = 0
    """Training seed."""
    every: int = 2000
    """Optimiser steps between development evaluations."""
    patience: int = 3
    """Evaluations in a row that fail to beat the best by its standard error before stopping."""
    cap_hours: float = 6.0
    """Training wall time (hours, evaluations not counted) after which the run stops."""
    max_steps: int = 200_000
    """Step count the run never passes (robomimic's BC-RNN default)."""
    trials: int = 20
    """Development trials per OS per stage."""
    stages: tuple[int, ...] = (1, 2, 3)
    """Stages of the development evaluations."""
    workers: int = 2
    """Evaluation worker processes."""
    horizon: int | None = None
    """Steps per stage episode of the evaluations (default: the registered horizon)."""
    resume: bool = False
    """Continue the run in OUT."""
    overwrite: bool = False
    """Delete the run in OUT and start afresh."""
    progress: bool = True
    """Show progress bars."""

    def __post_init__(self) -> None:
        for name in ("every", "patience", "max_steps", "trials"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
        if not self.cap_hours > 0:
            raise ValueError(f"--cap-hours must be > 0, got {self.cap_hours}")


def standard_error(rate: float, n: int) -> float:
    """Binomial standard error of a success rate over ``n`` trials."""
    return math.sqrt(max(rate * (1.0 - rate), 0.0) / n)


def plateau(curve: list[dict[str, float]], patience: int) -> dict[str, float | int | bool]:
    """The reference evaluation of a development curve, whether it has plateaued, and the
    evaluation to ship.

    An evaluation becomes the reference only if it beats the reference by more than the
    reference's standard error; ``misses`` counts the evaluations since, and the curve has
    plateaued when they reach ``patience``, unless nothing has succeeded yet (a standard error
    of 0 would count every 0 % as a miss). The file to ship is the highest success measured
    (``ship_step``, the earliest of equals).
    """
    best: dict[str, float] | None = None
    misses = 0
    for row in curve:
        if best is None or row["success"] > best["success"] + best["stderr"]:
            best, misses = row, 0
        else:
            misses += 1
    if best is None:
        return {"best_step": 0, "best_success": float("nan"), "misses": 0, "stop": False,
                "ship_step": 0, "ship_success": float("nan")}  # fmt: skip
    ship = max(curve, key=lambda r: (r["success"], -r["step"]))
    return {
        "best_step": int(best["step"]),
        "best_success": best["success"],
        "misses": misses,
        "stop": misses >= patience and best["success"] > 0,
        "ship_step": int(ship["step"]),
        "ship_success": ship["success"],
    }


def build_trainer(cmd: PlateauCommand) -> BCTrainer:
    prof = PROFILES[cmd.method](cmd.profile)
    if cmd.overwrite:  # the run's own files go with the trainer's (which BCTrainer deletes)
        for name in (CURVE_FILE, RESULT_FILE, BEST_FILE, "dev"):
            path = cmd.out / name
            if path.exists():
                print(f"--overwrite: deleting {path}")
                shutil.rmtree(path) if path.is_dir() else path.unlink()
    train = prof.train
    # Checkpoints fall on every evaluation step, so a kill never loses an evaluated policy.
    train = dataclasses.replace(
        train, steps=cmd.max_steps, checkpoint_every=math.gcd(train.checkpoint_every, cmd.every)
    )
    episodes = load_training_episodes(cmd.dataset, cmd.synthetic, seed=cmd.seed)
    return BCTrainer(
        prof.policy, dataclasses.replace(train, seed=cmd.seed), episodes, cmd.out,
        method=cmd.method, resume=cmd.resume, show_progress=cmd.progress,
        overwrite=cmd.overwrite,
    )  # fmt: skip


def evaluate_on_development(cmd: PlateauCommand, step: int, train_s: float) -> dict[str, float]:
    """Evaluate the run's current policy on development trials; the curve's row."""
    out = cmd.out / "dev" / f"step_{step}"
    argv = ["--checkpoint", str(cmd.out / POLICY_FILE), "--split", "development", "--seeds", "0",
            "--trials", str(cmd.trials), "--stages", *map(str, cmd.stages), "--workers",
            str(cmd.workers), "--out", str(out), "--allow-invalid"]  # fmt: skip
    argv += ["--horizon", str(cmd.horizon)] if cmd.horizon is not None else []
    argv += [] if cmd.progress else ["--no-progress"]
    if out.exists():  # a kill during this evaluation: run it again
        shutil.rmtree(out)
    if evaluate_cli.main(argv) != 0:
        raise RuntimeError(f"the development evaluation at step {step} failed ({out})")
    metrics = read_metrics(out)
    n = int(sum(metrics[f"eval/stage{s}/n_episodes"] for s in cmd.stages))
    rate = float(metrics["eval/average/success_rate"])
    row = {"step": step, "success": rate, "stderr": standard_error(rate, n), "n": n}
    row |= {f"stage{s}": metrics.get(f"eval/stage{s}/success_rate", "") for s in (1, 2, 3)}
    return row | {"train_s": train_s}


def read_curve(cmd: PlateauCommand, upto: int) -> list[dict[str, float]]:
    """The curve's rows up to the trainer's resumed step (later ones are evaluated again)."""
    path = cmd.out / CURVE_FILE
    rows = rewind(path, CURVE_FIELDS, "step", upto) if path.exists() else []
    return [{k: float(v) if v != "" else float("nan") for k, v in r.items()} for r in rows]


def train_s(trainer: BCTrainer) -> float:
    rows = read_rows(trainer.out_dir / "log.csv")
    return float(rows[-1]["elapsed_s"]) if rows else 0.0


def finish(cmd: PlateauCommand, curve, state, stopped_by: str) -> dict:
    """Write plateau.json (atomically) and copy the best evaluation's policy to ship."""
    result = {
        "stopped_by": stopped_by,
        "steps_trained": int(curve[-1]["step"]) if curve else 0,
        "train_hours": curve[-1]["train_s"] / 3600 if curve else 0.0,
        **state,
        "ship": f"{BEST_FILE}: the policy of the highest development success (ship_step)",
        "rule": f"stop after {cmd.patience} evaluations in a row within the reference's "
        "standard error (a new reference only above it; none while nothing succeeds), "
        f"{cmd.cap_hours} h of training or {cmd.max_steps} steps; ship the highest development "
        "success",
        "method": cmd.method,
        "profile": cmd.profile,
        "seed": cmd.seed,
    }
    atomic_write_bytes(cmd.out / RESULT_FILE, (json.dumps(result, indent=1) + "\n").encode())
    return result


def due(cmd: PlateauCommand, trainer: BCTrainer, curve: list[dict[str, float]]) -> bool:
    """Whether the trainer stands at an evaluation step not evaluated yet (also right after a
    resume that stopped between training and evaluating)."""
    at = trainer.step > 0 and (trainer.step % cmd.every == 0 or trainer.step >= cmd.max_steps)
    return at and (not curve or curve[-1]["step"] < trainer.step)


def copy_atomically(src: Path, dst: Path) -> None:
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    tmp.replace(dst)


def run(cmd: PlateauCommand) -> dict:
    trainer = build_trainer(cmd)
    curve = read_curve(cmd, trainer.step)
    while True:
        if due(cmd, trainer, curve):
            row = evaluate_on_development(cmd, trainer.step, train_s(trainer))
            # The file to ship first, the curve row after it: a kill between the two evaluates
            # this step again (its row is missing) instead of naming a file never copied.
            if plateau([*curve, row], cmd.patience)["ship_step"] == trainer.step:
                copy_atomically(cmd.out / POLICY_FILE, cmd.out / BEST_FILE)
            append_row(cmd.out / CURVE_FILE, CURVE_FIELDS, row)
            curve.append(row)
        state = plateau(curve, cmd.patience)
        if state["stop"]:
            return finish(cmd, curve, state, "plateau")
        if curve and curve[-1]["train_s"] >= cmd.cap_hours * 3600:
            return finish(cmd, curve, state, "cap")
        if trainer.step >= cmd.max_steps:
            return finish(cmd, curve, state, "max_steps")
        trainer.run(stop_at=(trainer.step // cmd.every + 1) * cmd.every)


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.cli(PlateauCommand, args=argv, prog="python -m benchmarks.plateau")
    try:
        result = run(cmd)
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
