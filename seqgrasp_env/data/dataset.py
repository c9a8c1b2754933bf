"""Load collected demonstrations as :class:`seqgrasp_env.data.episodes.Episode` lists.

The collector (``python -m seqgrasp_env.data.collect``) stores one ``.npz`` per episode under
``<root>/stage<i>/`` (format: :mod:`seqgrasp_env.data.episode_files`). ``export_minari`` turns
a stage folder into the Minari dataset ``seqgrasp/expert-stage<i>-v0`` (HDF5);
``load_minari_episodes`` reads it back. :func:`load_dataset` takes any of these by path or id.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.data.episodes import Episode


def load_episode_file(path: str | Path) -> Episode:
    """One episode file; corrupt, truncated or foreign files raise ValueError naming the file."""
    path = Path(path)
    data = ef.read_episode(path)
    obs = {k: data[f"obs_{k}"] for k in ("opposition", "history", "qpos", "point_cloud")}
    meta = {
        "object": str(data["object"]),
        "stage": int(data["stage"]),
        "os_sequence": ef.episode_sequence(data),
        "point_cloud_cameras": ef.episode_cameras(data),
        "seed": int(data["seed"]),
        "success": bool(data["success"]),
        "file": str(path),
    }
    infos = {k: v for k, v in data.items() if k.startswith("reward_")}
    return Episode(
        observations=obs,
        actions=data["actions"],
        rewards=data["rewards"],
        metadata=meta,
        infos=infos,
    )


def load_episodes(
    root: str | Path, stages=(1, 2, 3), successful_only: bool = True
) -> list[Episode]:
    """All episodes under ``root`` (a collection folder, or one stage folder)."""
    root = Path(root)
    if not root.exists():
        raise ValueError(
            f"dataset folder {root} does not exist; collect it with "
            f"`python -m seqgrasp_env.data.collect --stage 1 --out {root}`"
        )
    files = (
        ef.list_files(root)
        if root.name.startswith("stage")
        else sorted(f for s in stages for f in ef.stage_files(root, s))
    )
    episodes = [load_episode_file(f) for f in files]
    if successful_only:
        episodes = [e for e in episodes if e.metadata["success"]]
    if not episodes:
        raise ValueError(f"no {'successful ' if successful_only else ''}episodes under {root}")
    return episodes


def dataset_cameras(episodes: list[Episode]) -> tuple[str, ...] | None:
    """The cameras every episode's clouds were rendered with (a policy trained on them must be
    evaluated with the same sensor); ``None`` when no episode says (synthetic data).

    Raises:
        ValueError: episodes rendered with different cameras (a mixed dataset).
    """
    found = {
        tuple(e.metadata["point_cloud_cameras"])
        for e in episodes
        if e.metadata.get("point_cloud_cameras") is not None
    }
    if len(found) > 1:
        raise ValueError(
            f"the dataset mixes point clouds of different cameras {sorted(found)}: "
            "re-collect (or re-render) it with one sensor"
        )
    return found.pop() if found else None


# ---------------------------------------------------------------------------------- Minari
#: Sidecar written next to every exported Minari dataset: names this format and its version,
#: so that a foreign or outdated dataset is refused with a clear message.
SIDECAR = "seqgrasp_format.json"
#: 2: infos hold reward contributions ``reward_<part>`` and ``reward_raw_<term>`` (1: raw terms
#: as ``reward_<term>``, still read; :func:`episode_files.upgrade_reward_keys`). 3: every
#: episode's options name the cameras of its clouds (``point_cloud_cameras``; before: the one
#: camera of ``episode_files.LEGACY_CAMERAS``).
MINARI_FORMAT = 3
MINARI_READ_FORMATS = (1, 2, 3)


def minari_dataset_id(stage: int) -> str:
    return f"seqgrasp/expert-stage{stage}-v0"


def _episode_buffer(path: Path, index: int):
    """One episode file -> a Minari ``EpisodeBuffer`` (observations, actions, infos, options)."""
    # minari (and h5py) only when a Minari dataset is written or read: the .npz path stays light
    from minari.data_collector import EpisodeBuffer

    data = ef.read_episode(path)
    t = data["actions"].shape[0]
    infos = {
        k: np.concatenate([[0.0], data[k]]).astype(np.float32)
        for k in data
        if k.startswith("reward_")
    }  # reset has no reward: 0
    infos.update(mj_state=data["mj_state"], is_success=data["is_success"], held=data["held"])
    options = {
        "stage": int(data["stage"]),
        "opposition": str(data["opposition"]),
        "object": str(data["object"]),
        "history": str(data["history"]),
        "success": bool(data["success"]),
        "source_file": path.name,
        # version-1 files predate the in-model OSC: their arm ctrl holds motor torques
        "arm_actuation": str(data.get("arm_actuation", "motor")),
        "point_cloud_cameras": ef.format_cameras(ef.episode_cameras(data)),
    }
    # h5py stores no numpy unicode arrays: string fields go in as Python lists of str.
    init = ef.state_dict(data, "init_")
    if init:
        options["init_state"] = init
    return EpisodeBuffer(
        id=index,
        seed=int(data["seed"]),
        options=options,
        observations={k[4:]: data[k] for k in data if k.startswith("obs_")},
        actions=data["actions"],
        rewards=list(data["rewards"].astype(float)),
        terminations=[False] * t,
        truncations=[False] * (t - 1) + [True],
        infos=infos,
    )


def export_minari(
    root: str | Path, stage: int, minari_root: str | Path, successful_only: bool = True
) -> Path:
    """Write the stage's episodes as the Minari dataset ``seqgrasp/expert-stage<i>-v0``.

    The dataset is built in a temporary folder and moved into ``minari_root`` with one rename,
    so an interrupted export never leaves a half-written dataset behind.
    """
    buffers = []
    for f in ef.stage_files(root, stage):
        if successful_only and not bool(ef.read_header(f)["success"]):
            continue
        buffers.append(_episode_buffer(f, len(buffers)))
    if not buffers:
        raise ValueError(f"no episodes to export under {ef.stage_dir(root, stage)}")
    minari_root = Path(minari_root).resolve()
    minari_root.mkdir(parents=True, exist_ok=True)
    dataset_id = minari_dataset_id(stage)
    final = minari_root / dataset_id
    tmp_root = Path(tempfile.mkdtemp(dir=minari_root, prefix=".export-"))
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp_root)
    try:
        built = _build_minari(tmp_root, dataset_id, stage, buffers)
        if final.exists():
            shutil.rmtree(final)
        final.parent.mkdir(parents=True, exist_ok=True)
        (minari_root / "seqgrasp").mkdir(exist_ok=True)
        ns = tmp_root / "seqgrasp" / "namespace_metadata.json"
        if ns.exists() and not (minari_root / "seqgrasp" / "namespace_metadata.json").exists():
            shutil.copy(ns, minari_root / "seqgrasp" / "namespace_metadata.json")
        os.replace(built, final)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
        _restore_env("MINARI_DATASETS_PATH", old)
    return final


def _build_minari(tmp_root: Path, dataset_id: str, stage: int, buffers: list) -> Path:
    """Create the dataset from ``buffers`` under ``tmp_root`` (``$MINARI_DATASETS_PATH`` must
    point there) with its :data:`SIDECAR`; returns its folder."""
    # minari (and h5py) only when a Minari dataset is written or read: the .npz path stays light
    import minari

    # The env spec stored in the dataset needs SeqGrasp-v0 registered: importing this module
    # ran seqgrasp_env/__init__, which registers it.
    minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env="SeqGrasp-v0",
        algorithm_name="SeqGrasp expert (Algorithm 1)",
        data_format="hdf5",
        description=f"SeqGrasp-v0 stage {stage} expert demonstrations, "
        f"format {MINARI_FORMAT}; infos hold the reward parts (reward_<part> sum to the reward), "
        "the raw terms (reward_raw_<term>) and mj_state (mjSTATE_INTEGRATION).",
    )
    built = tmp_root / dataset_id
    sidecar = {"format": "seqgrasp-expert", "version": MINARI_FORMAT, "stage": stage}
    (built / SIDECAR).write_text(json.dumps({**sidecar, "episodes": len(buffers)}))
    return built


def _restore_env(name: str, old: str | None) -> None:
    """Put environment variable ``name`` back to ``old`` (``None``: unset)."""
    if old is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = old


def open_minari(stage: int, minari_root: str | Path):
    """Open an exported dataset; foreign, outdated or truncated datasets raise ValueError."""
    # minari (and h5py) only when a Minari dataset is written or read: the .npz path stays light
    import minari

    folder = Path(minari_root).resolve() / minari_dataset_id(stage)
    if not folder.exists():
        raise ValueError(
            f"Minari dataset {folder} does not exist; export it with "
            f"`python -m seqgrasp_env.data.dataset export --stage {stage}`"
        )
    sidecar = folder / SIDECAR
    if not sidecar.exists():
        raise ValueError(f"{folder} is not a SeqGrasp dataset (no {SIDECAR})")
    meta = json.loads(sidecar.read_text())
    if meta.get("format") != "seqgrasp-expert" or meta.get("version") not in MINARI_READ_FORMATS:
        raise ValueError(
            f"{folder}: dataset format {meta}, this package reads "
            f"seqgrasp-expert version {' or '.join(map(str, MINARI_READ_FORMATS))}"
        )
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(minari_root).resolve())
    try:
        ds = minari.load_dataset(minari_dataset_id(stage))
        if ds.total_episodes != meta["episodes"]:
            raise ValueError(
                f"{folder} holds {ds.total_episodes} episodes, "
                f"its sidecar says {meta['episodes']}: truncated"
            )
    except ValueError:
        raise
    except Exception as exc:  # h5py / minari errors on damaged files
        raise ValueError(f"Minari dataset {folder} cannot be read: {exc}") from None
    finally:  # the dataset keeps its own path: leave the caller's environment as it was
        _restore_env("MINARI_DATASETS_PATH", old)
    return ds


def load_minari_episodes(stage: int, minari_root: str | Path) -> list[Episode]:
    """The exported stage dataset as :class:`Episode` objects."""
    ds = open_minari(stage, minari_root)
    sidecar = Path(minari_root).resolve() / minari_dataset_id(stage) / SIDECAR
    version = int(json.loads(sidecar.read_text())["version"])
    meta = list(ds.storage.get_episode_metadata(range(ds.total_episodes)))
    episodes = []
    for ep, md in zip(ds.iterate_episodes(), meta, strict=True):
        opts = md.get("options", {})
        hist = ef.parse_sequence(opts.get("history", ""))
        episodes.append(
            Episode(
                observations={k: np.asarray(v) for k, v in ep.observations.items()},
                actions=np.asarray(ep.actions, np.float32),
                rewards=np.asarray(ep.rewards, np.float32),
                metadata={
                    "object": opts.get("object"),
                    "stage": int(opts.get("stage", stage)),
                    "os_sequence": hist + [opts.get("opposition")],
                    "seed": md.get("seed"),
                    "point_cloud_cameras": ef.parse_cameras(opts.get("point_cloud_cameras")),
                    "success": bool(opts.get("success", True)),
                },
                infos=ef.upgrade_reward_keys(
                    {k: np.asarray(v) for k, v in ep.infos.items()}, version
                ),
            )
        )
    return episodes


# ------------------------------------------------------------------------- by path or id
#: The id naming all three stage datasets together.
ALL_STAGES_ID = "seqgrasp/expert-v0"


def default_minari_root() -> Path:
    """Where dataset ids are looked up: ``$MINARI_DATASETS_PATH``, else ``data/minari``."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or "data/minari")


def _is_collection(path: Path) -> bool:
    if path.name.startswith("stage") and ef.list_files(path):
        return True
    return any(ef.stage_dir(path, s).is_dir() for s in (1, 2, 3))


def _minari_stages(root: Path) -> list[int]:
    """Stages exported under a Minari root folder."""
    return [s for s in (1, 2, 3) if (root / minari_dataset_id(s)).is_dir()]


def load_dataset(
    source: str | Path, stages=(1, 2, 3), successful_only: bool = True
) -> list[Episode]:
    """Episodes of ``stages`` from any form of the expert dataset:

    - a collection folder of :mod:`seqgrasp_env.data.collect` (or one of its stage folders);
    - a dataset id ``seqgrasp/expert-stage<i>-v0`` (that stage; ``stages`` is not applied) or
      ``seqgrasp/expert-v0`` (every stage of ``stages``, each of which must exist), looked up
      under :func:`default_minari_root`;
    - a Minari root folder (``<root>/seqgrasp/expert-stage<i>-v0``): the stages of ``stages``
      exported there; or one exported dataset folder.

    Nothing matching raises ValueError naming what was tried.
    """
    text = str(source)
    stage_ids = {minari_dataset_id(s): s for s in (1, 2, 3)}
    if text in stage_ids or text == ALL_STAGES_ID:
        root = default_minari_root()
        wanted = [stage_ids[text]] if text in stage_ids else list(stages)
        episodes = [e for s in wanted for e in load_minari_episodes(s, root)]
    else:
        path = Path(source)
        if path.is_dir() and _is_collection(path):
            return load_episodes(path, stages=stages, successful_only=successful_only)
        if path.is_dir() and (path / SIDECAR).is_file():  # one dataset folder
            stage = int(json.loads((path / SIDECAR).read_text())["stage"])
            episodes = load_minari_episodes(stage, path.parent.parent)
        elif path.is_dir() and _minari_stages(path):
            found = [s for s in _minari_stages(path) if s in stages]
            if not found:
                raise ValueError(
                    f"Minari root {path} holds stages {_minari_stages(path)}, "
                    f"none of the requested {list(stages)}"
                )
            episodes = [e for s in found for e in load_minari_episodes(s, path)]
        else:
            raise ValueError(
                f"cannot load dataset {text!r}: it is not a collection folder "
                f"({path}/stage<i>/*.npz, {'exists' if path.exists() else 'does not exist'}), "
                f"not a Minari root ({path}/seqgrasp/expert-stage<i>-v0) or dataset folder, "
                f"and not a dataset id (known: {ALL_STAGES_ID}, {', '.join(stage_ids)}; looked "
                f"up under {default_minari_root()}, set by $MINARI_DATASETS_PATH)"
            )
    if successful_only:
        episodes = [e for e in episodes if e.metadata["success"]]
    if not episodes:
        raise ValueError(f"no {'successful ' if successful_only else ''}episodes in {text}")
    return episodes


@dataclass(frozen=True)
class ExportConfig:
    """Write collected episodes as Minari datasets (seqgrasp/expert-stage<i>-v0)."""

    root: str = "data/demos"
    """collection folder of python -m seqgrasp_env.data.collect"""
    stage: tuple[int, ...] = (1, 2, 3)
    """stages to export"""
    minari_root: str = "data/minari"
    """Minari root folder the datasets go under"""

    def __post_init__(self) -> None:
        if not self.stage or any(s not in (1, 2, 3) for s in self.stage):
            raise ValueError(f"--stage takes stages of 1, 2, 3, got {list(self.stage)}")


def main(argv=None) -> None:
    """``python -m seqgrasp_env.data.dataset export [--root ...] [--stage ...]``."""
    args = tyro.extras.subcommand_cli_from_dict(
        {"export": ExportConfig},
        args=argv,
        prog="python -m seqgrasp_env.data.dataset",
        description="SeqGrasp dataset tools.",
    )
    for stage in args.stage:
        path = export_minari(args.root, stage, args.minari_root)
        print(f"stage {stage}: wrote {path}")


if __name__ == "__main__":
    main()
