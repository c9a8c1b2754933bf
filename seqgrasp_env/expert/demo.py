"""The main job on the default configuration: the expert through a 3-object sequence.

    python -m seqgrasp_env.expert.demo [--seed 0] [--sequence f2 f1 f3] [--objects ...] [--out sequence.mp4]

Stage 1 from the home pose, then stages 2 and 3 from the end state of the stage before, each
grasp with its own opposition space. Prints one outcome line per stage and writes a video of
the whole sequence (``sequence.mp4``; PNG frames in ``sequence_frames/`` if no encoder).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0; picks EGL/OSMesa without a display)
from seqgrasp_env.expert import run_expert_episode


def write_video(frames: list[np.ndarray], out: Path, fps: int) -> Path:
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--sequence",
        nargs="+",
        default=["f2", "f1", "f3"],
        help="OS of each stage (f2->f1->f3 is the expert's most reliable triple)",
    )
    parser.add_argument("--objects", nargs="+", default=["sphere_s", "cylinder_m", "box_l"])
    parser.add_argument("--out", default="sequence.mp4")
    parser.add_argument("--no-video", action="store_true")
    args = parser.parse_args(argv)
    if len(args.objects) != len(args.sequence):
        parser.error("--objects needs one object per stage of --sequence")

    env = gym.make(
        "SeqGrasp-v0", render_mode=None if args.no_video else "rgb_array", width=480, height=360
    )
    frames, state = [], None

    def film(k, *_):
        if not args.no_video and k % 2 == 0:
            frames.append(env.render())

    for i, (os_, obj) in enumerate(zip(args.sequence, args.objects), start=1):
        options = {"stage": i, "opposition": os_, "object": obj}
        if state is not None:
            options["init_state"] = state
        res = run_expert_episode(env, seed=args.seed + i - 1, options=options, on_step=film)
        info, ok = res["info"], res["success"]
        held = (
            ", ".join(
                f"{o}:{'held' if h else 'DROPPED'}"
                for o, h in zip(info["held_objects"], info["held"])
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
