"""Load collected demonstrations as :class:`seqgrasp_env.episodes.Episode` lists.

The collector (``python -m seqgrasp_env.collect``) stores one ``.npz`` per episode under
``<root>/stage<i>/``. Per file: ``format`` (1), ``stage``, ``object``, ``opposition``,
``history`` ("f4->f2"), ``seed``, ``success``; per step ``obs_opposition`` (T+1, 4),
``obs_history`` (T+1, 8), ``obs_qpos`` (T+1, 23), ``obs_point_cloud`` (T+1, M, 3),
``actions`` (T, 22), ``rewards`` (T,), ``reward_<term>`` (T,); for successes ``final_*``, the
:class:`~seqgrasp_env.state.StageState` that starts the next stage. The Minari export named in
issue 3 is not written yet (README "Dataset").
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from seqgrasp_env.collect import EPISODE_FORMAT
from seqgrasp_env.episodes import Episode

_REQUIRED = ("format", "stage", "object", "opposition", "success", "obs_opposition",
             "obs_history", "obs_qpos", "obs_point_cloud", "actions", "rewards")


def load_episode_file(path: str | Path) -> Episode:
    """One episode file; corrupt, truncated or foreign files raise ValueError naming the file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as d:
            data = {k: d[k] for k in d.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ValueError(f"episode file {path} is corrupt or truncated: {exc}") from None
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise ValueError(f"{path} is not a SeqGrasp episode file (missing {missing})")
    if int(data["format"]) != EPISODE_FORMAT:
        raise ValueError(f"{path}: episode format {int(data['format'])}, this package reads "
                         f"{EPISODE_FORMAT}")
    obs = {k: data[f"obs_{k}"] for k in ("opposition", "history", "qpos", "point_cloud")}
    hist = str(data.get("history", np.array(""))).split("->")
    meta = {"object": str(data["object"]), "stage": int(data["stage"]),
            "os_sequence": [h for h in hist if h] + [str(data["opposition"])],
            "seed": int(data["seed"]), "success": bool(data["success"]), "file": str(path)}
    infos = {k: v for k, v in data.items() if k.startswith("reward_")}
    return Episode(observations=obs, actions=data["actions"], rewards=data["rewards"],
                   metadata=meta, infos=infos)


def load_episodes(root: str | Path, stages=(1, 2, 3), successful_only: bool = True) -> list[Episode]:
    """All episodes under ``root`` (a collection folder, or one stage folder)."""
    root = Path(root)
    if not root.exists():
        raise ValueError(f"dataset folder {root} does not exist; collect it with "
                         "`python -m seqgrasp_env.collect --stage 1 --out {root}`")
    files = sorted(root.glob("*.npz")) if root.name.startswith("stage") else sorted(
        f for s in stages for f in (root / f"stage{s}").glob("*.npz"))
    episodes = [load_episode_file(f) for f in files]
    if successful_only:
        episodes = [e for e in episodes if e.metadata["success"]]
    if not episodes:
        raise ValueError(f"no {'successful ' if successful_only else ''}episodes under {root}")
    return episodes
