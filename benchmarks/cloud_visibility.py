"""How much of the target the policy's point cloud shows, per OS and episode phase.

Issue #9 asks why MoDex-BC rarely reproduces the stage-1 side grasp f4 (8/60 against the
expert's 94 %). This reads the recorded observations of a collection folder and prints, per OS,
the median number of *distinct* points among the M = 512 of ``obs_point_cloud`` every
``--every`` steps (the sensor fills M by resampling what it sees, so the distinct count is what
the policy actually learns from), plus the fraction of steps with fewer than 5 distinct points.

    python benchmarks/cloud_visibility.py --root data/demos --stage 1 [--per-os 30] [--every 10]
"""

from __future__ import annotations

import argparse

import numpy as np

from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.opposition import OPPOSITION_SPACES


def distinct_points(cloud: np.ndarray) -> int:
    """Number of distinct points (rounded to 1 um) of one (M, 3) cloud."""
    return len(np.unique(np.round(cloud, 6), axis=0))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="data/demos")
    ap.add_argument("--stage", type=int, default=1)
    ap.add_argument("--per-os", type=int, default=30, help="episodes read per OS")
    ap.add_argument("--every", type=int, default=10, help="step stride")
    args = ap.parse_args(argv)
    files = ef.stage_files(args.root, args.stage)
    if not files:
        raise SystemExit(f"no stage-{args.stage} episode files under {args.root}")
    print(
        f"stage {args.stage}, {args.root}: median distinct cloud points at steps "
        f"0, {args.every}, {2 * args.every}, ... (M = 512)"
    )
    for os_ in OPPOSITION_SPACES:
        chosen = [f for f in files if f"_{os_}_" in f.name][: args.per_os]
        rows, blind = [], []
        for f in chosen:
            pc = ef.read_episode(f)["obs_point_cloud"]
            counts = [distinct_points(pc[t]) for t in range(0, pc.shape[0], args.every)]
            rows.append(counts)
            blind.append(np.mean([distinct_points(c) < 5 for c in pc]))
        n = min(len(r) for r in rows)
        med = np.median(np.array([r[:n] for r in rows]), axis=0).astype(int)
        print(
            f"{os_}: {len(chosen)} episodes  {' '.join(f'{m:4d}' for m in med)}   "
            f"steps with < 5 distinct points: {100 * np.mean(blind):.0f} %"
        )


if __name__ == "__main__":
    main()
