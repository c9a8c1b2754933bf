"""``python -m benchmarks.sequence_video``: a learned policy through a full 3-object sequence in
SeqGrasp-Sequence-v0, as a video, with that sequence's success rate over 20 seeds beside it.

    python -m benchmarks.sequence_video            # shipped MoDex, else MoDex-BC
    python -m benchmarks.sequence_video --checkpoint runs/x/policy.safetensors --out runs/video

**The fixed rule (no cherry-picking).** The sequence is the first feasible stage-3 sequence of
the evaluation protocol, ``FEASIBLE_STAGE3[0]`` = f2 -> f1 -> f3 (also the expert's most
reliable triple, docs/methods/expert.md); the seeds are the first 20 evaluation seeds,
100000 .. 100019 (objects and poses drawn by the seed); the video is seed 100000, whatever its
outcome. Every seed is played once without rendering, on the harness's full-sequence workers
(:func:`modex_policies.evaluation.sequences.run_sequence_trials`); the filmed replay of seed
100000 must reproduce its outcome (it is the same seeded episode), else the script fails.

The policy is the shipped MoDex checkpoint when one exists, otherwise the shipped MoDex-BC
(the README says which one the video shows). Frames come from a free camera that follows the
palm at 55 cm, so the fingers are visible; each frame is labelled with the OS sequence, the
stage and the number of objects held. Writes ``OUT/sequence_<method>.mp4`` and
``OUT/sequence_<method>.md`` (the rule, the per-seed outcomes, the rate with a Wilson 95 %
interval).
"""

from __future__ import annotations

# isort: off
# First, before mujoco: importing seqgrasp_env picks the offscreen GL (EGL or OSMesa without a
# display), which MuJoCo reads once, when it is imported; it also registers the envs.
import seqgrasp_env  # noqa: F401

# isort: on
import functools
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import torch
import tyro
from PIL import Image, ImageDraw, ImageFont

from modex_policies.core.checkpoint import load_policy
from modex_policies.core.sensor import sensor_kwargs
from modex_policies.core.shipped import checkpoint_path
from modex_policies.evaluation.benchmark import benchmark_version
from modex_policies.evaluation.cache import checkpoint_trained_on, package_commit
from modex_policies.evaluation.guards import check_writable
from modex_policies.evaluation.sequences import SequenceSpec, run_sequence_trials
from modex_policies.evaluation.stats import wilson_interval
from modex_policies.evaluation.trial import seed_everything
from seqgrasp_env.data.manifest import manifest_id, sha256_file
from seqgrasp_env.env import _offscreen_renderer
from seqgrasp_env.expert.demo import write_video
from seqgrasp_env.npzio import atomic_write_bytes
from seqgrasp_env.protocol import FEASIBLE_STAGE3
from seqgrasp_env.sequence import run_sequence

#: The fixed rule (module docstring).
RULE_SEQUENCE_INDEX = 0
RULE_SEEDS = tuple(range(100_000, 100_020))
#: The shipped checkpoints filmed by default, the first one found (``modex_policies.core.shipped``).
CANDIDATES = ("modex", "modex-bc")


def default_checkpoint() -> Path:
    for c in CANDIDATES:
        try:
            return checkpoint_path(c)
        except FileNotFoundError as e:
            missing = e
    raise FileNotFoundError(f"none of the shipped checkpoints {CANDIDATES} is found: {missing}")


def play(
    checkpoint: str,
    seed: int,
    sequence: tuple[str, ...],
    film: bool = False,
    size: tuple[int, int] = (480, 360),
) -> tuple[dict, list[np.ndarray]]:
    """One seeded sequence episode, seeded like the harness's full-sequence trials; with
    ``film``, the labelled frames."""
    torch.set_num_threads(1)
    policy = load_policy(checkpoint)
    env = gym.make("SeqGrasp-Sequence-v0", **sensor_kwargs(policy.point_cloud_cameras))
    frames: list[np.ndarray] = []
    cam = renderer = None
    if film:
        base = env.unwrapped
        renderer = _offscreen_renderer(base.model, size[1], size[0])
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.distance, cam.azimuth, cam.elevation = 0.55, 135.0, -25.0
        cam.lookat[:] = base.physics.palm_centre()

    def on_step(obs, info):
        if not film:
            return
        base = env.unwrapped
        # follow the palm, smoothed so the view does not shake with every finger motion
        cam.lookat[:] = 0.8 * np.asarray(cam.lookat) + 0.2 * base.physics.palm_centre()
        renderer.update_scene(base.data, camera=cam)
        frames.append(label(renderer.render().copy(), info))

    seed_everything(seed)
    result = run_sequence(
        env, policy, seed=seed, options={"sequence": list(sequence)}, on_step=on_step
    )
    env.close()
    return result, frames


def label(frame: np.ndarray, info: dict) -> np.ndarray:
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=15)
    seq = " -> ".join(
        f"[{o}]" if k == info["stage"] - 1 else o for k, o in enumerate(info["sequence"])
    )
    held = int(info["stages_completed"])
    text = f"OS sequence {seq}   stage {info['stage']}   objects held {held}/3"
    if info["end_reason"]:
        text += f"   {info['end_reason'].upper()}"
    draw.rectangle([0, 0, img.width, 22], fill=(0, 0, 0))
    draw.text((6, 3), text, fill=(255, 255, 255), font=font)
    return np.asarray(img)


@dataclass
class VideoCommand:
    """A learned policy through a full 3-object sequence in SeqGrasp-Sequence-v0, as a video,
    with that sequence's success rate over 20 seeds beside it."""

    checkpoint: Path | None = None
    """Policy checkpoint, or a shipped checkpoint's name (default: the shipped MoDex, else
    MoDex-BC)."""
    out: Path = Path("runs/tables")
    """Folder of the video and its report."""
    workers: int = 2
    """Worker processes of the full-sequence runner."""


def run_rule_seeds(ckpt: Path, cameras, sequence, workers: int) -> list[dict]:
    """The rule's 20 seeds on the harness's full-sequence workers, in seed order."""
    specs = [SequenceSpec(0, t, s, ">".join(sequence)) for t, s in enumerate(RULE_SEEDS)]
    by_seed: dict[int, dict] = {}
    run_sequence_trials(
        functools.partial(load_policy, str(ckpt)),
        specs,
        workers,
        lambda row: by_seed.update({row["env_seed"]: row}),
        env_kwargs=sensor_kwargs(cameras),
    )
    return [by_seed[s] for s in RULE_SEEDS]


def report_lines(method: str, ckpt: Path, sequence, outcomes: list[dict], wall: float):
    """``sequence_<method>.md``: the rule, the rate with Wilson intervals, each seed."""
    n = len(outcomes)
    counts = [sum(o["stages_completed"] >= k for o in outcomes) for k in (1, 2, 3)]
    lines = [
        f"# {method}: full sequence {' -> '.join(sequence)} in SeqGrasp-Sequence-v0",
        "",
        f"Checkpoint `{Path(ckpt).name}`. Rule: sequence FEASIBLE_STAGE3[{RULE_SEQUENCE_INDEX}], "
        f"seeds {RULE_SEEDS[0]}..{RULE_SEEDS[-1]}, video = seed {RULE_SEEDS[0]} "
        f"(stages completed: {outcomes[0]['stages_completed']}, {outcomes[0]['end_reason']}). "
        f"Wall time {wall:.0f} s.",
        "",
        f"Checkpoint sha256 `{sha256_file(ckpt)}`, trained on manifest "
        f"`{checkpoint_trained_on(Path(ckpt))}`; episodes on manifest `{manifest_id()}`, "
        f"benchmark {benchmark_version()}, commit `{package_commit()}`.",
        "",
        "| objects held at the end | seeds | % | Wilson 95 % |",
        "|---|---|---|---|",
    ]
    for k, c in zip((1, 2, 3), counts, strict=True):
        lo, hi = wilson_interval(c, n)
        lines.append(f"| >= {k} | {c}/{n} | {100 * c / n:.0f} | {100 * lo:.0f}-{100 * hi:.0f} |")
    lines += ["", "| seed | objects | stages completed | end |", "|---|---|---|---|"]
    lines += [
        f"| {s} | {o['objects'].replace('>', ', ')} | {o['stages_completed']} | {o['end_reason']} |"
        for s, o in zip(RULE_SEEDS, outcomes, strict=True)
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    cmd = tyro.cli(VideoCommand, args=argv, prog="python -m benchmarks.sequence_video")
    try:
        check_writable(cmd.out, "folder", "--out")  # before the 20 seeds, not after
        ckpt = checkpoint_path(cmd.checkpoint) if cmd.checkpoint else default_checkpoint()
        loaded = load_policy(ckpt)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    method, sequence = loaded.method, FEASIBLE_STAGE3[RULE_SEQUENCE_INDEX]
    t0 = time.perf_counter()
    outcomes = run_rule_seeds(ckpt, loaded.point_cloud_cameras, sequence, cmd.workers)
    filmed, frames = play(str(ckpt), RULE_SEEDS[0], sequence, film=True)
    replay = {k: filmed[k] for k in ("stages_completed", "end_reason", "steps")}
    if replay != {k: outcomes[0][k] for k in replay}:
        raise RuntimeError(
            f"the filmed replay of seed {RULE_SEEDS[0]} differs from its run: "
            f"{replay} vs {outcomes[0]}"
        )
    cmd.out.mkdir(parents=True, exist_ok=True)
    video = write_video(frames, cmd.out / f"sequence_{method}.mp4", fps=20)
    wall = time.perf_counter() - t0
    lines = report_lines(method, ckpt, sequence, outcomes, wall)
    report = cmd.out / f"sequence_{method}.md"
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    record = {
        "checkpoint": str(ckpt),
        "sequence": sequence,
        "seeds": RULE_SEEDS,
        "outcomes": outcomes,
        "wall_s": wall,
    }
    text = json.dumps(record, indent=2) + "\n"
    atomic_write_bytes(cmd.out / f"sequence_{method}.json", text.encode())
    print("\n".join(lines[:9]))
    print(f"wrote {video} and {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
