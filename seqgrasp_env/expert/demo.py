"""The main job on the default configuration: the expert through a 3-object sequence.

    python -m seqgrasp_env.expert.demo [--seed 0] [--sequence f2 f1 f3] [--objects ...] \
        [--out sequence.mp4] [--no-video]

Stage 1 from the home pose, then stages 2 and 3 from the end state of the stage before, each
grasp with its own opposition space. Prints one outcome line per stage and writes a video of
the whole sequence (``sequence.mp4``; PNG frames in ``sequence_frames/`` if no encoder).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro

# seqgrasp_env/__init__ (run by importing any of its modules) registers SeqGrasp-v0 and picks
# EGL/OSMesa without a display.
from seqgrasp_env.expert import run_expert_episode


def write_video(frames: list[np.ndarray], out: Path, fps: int) -> Path:
    # imageio (and its ffmpeg plugin) only when a video is written
    import imageio.v2 as imageio

    try:
        imageio.mimsave(out, frames, fps=fps, macro_block_size=1)
        return out
    except Exception as exc:  # no ffmpeg encoder: fall back to PNG frames
        folder = out.with_suffix("").parent / "sequence_frames"
        folder.mkdir(exist_ok=True)
        for i, f in enumerate(frames):
            imageio.imwrite(folder / f"{i:04d}.png", f)
        print(f"video encoder unavailable ({exc}); wrote PNG frames to {folder}")
        return folder


@dataclass(frozen=True)
class DemoConfig:
    """The expert through a 3-object sequence, with a video."""

    seed: int = 0
    """seed of stage 1 (stage i uses seed + i - 1)"""
    sequence: tuple[str, ...] = ("f2", "f1", "f3")
    """OS of each stage (f2->f1->f3 is the expert's most reliable triple)"""
    objects: tuple[str, ...] = ("sphere_s", "cylinder_m", "box_l")
    """object of each stage"""
    out: str = "sequence.mp4"
    """video file (PNG frames in sequence_frames/ beside it if no encoder)"""
    video: bool = True
    """render and write the video (--no-video: only the outcome lines)"""

    def __post_init__(self) -> None:
        if len(self.objects) != len(self.sequence):
            raise ValueError("--objects needs one object per stage of --sequence")


def main(argv=None) -> int:
    args = tyro.cli(DemoConfig, args=argv, prog="python -m seqgrasp_env.expert.demo")
    env = gym.make(
        "SeqGrasp-v0", render_mode="rgb_array" if args.video else None, width=480, height=360
    )
    frames, state = [], None

    def film(k, *_):
        if args.video and k % 2 == 0:
            frames.append(env.render())

    for i, (os_, obj) in enumerate(zip(args.sequence, args.objects, strict=True), start=1):
        options = {"stage": i, "opposition": os_, "object": obj}
        if state is not None:
            options["init_state"] = state
        res = run_expert_episode(env, seed=args.seed + i - 1, options=options, on_step=film)
        info, ok = res["info"], res["success"]
        held = (
            ", ".join(
                f"{o}:{'held' if h else 'DROPPED'}"
                for o, h in zip(info["held_objects"], info["held"], strict=True)
            )
            or "none"
        )
        print(
            f"stage {i}: OS {os_} object {obj:<12} success={ok}  lift={info['target_dz']:.3f} m"
            f"  earlier objects: {held}"
        )
        if not ok:  # the outcome line reports it; the job itself ran
            break
        if i < len(args.sequence):
            state = env.unwrapped.stage_state()
    if frames:
        where = write_video(frames, Path(args.out), fps=10)
        print(f"wrote {where}")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
