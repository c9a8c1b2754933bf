"""The collector's per-episode ``.npz`` files: layout, schema, writing and every read.

A collection folder ``<root>`` holds one folder per stage, ``<root>/stage<i>/``, and in it one
file ``<job id>.npz`` per finished job (successful or not), written atomically (temporary file +
rename, :func:`seqgrasp_env.npzio.atomic_savez`) so a killed run never leaves half a file.
Format version 3 (``EPISODE_FORMAT``), compressed ``.npz``, no pickles:

| key                 | shape / dtype     | meaning                                             |
|---------------------|-------------------|-----------------------------------------------------|
| format              | () int            | 3                                                   |
| stage               | () int            | the stage of the episode                            |
| object              | () str            | catalogue name of the object grasped                |
| opposition          | () str            | the OS of this grasp                                |
| history             | () str            | earlier OSes, :func:`format_sequence` ("f4->f2")    |
| seed                | () int            | the reset seed                                      |
| success             | () bool           | the episode's final ``is_success``                  |
| planner_error       | () str            | why no grasp was planned ("" if one was)            |
| mj_state            | (T+1, S) float64  | MuJoCo ``mjSTATE_INTEGRATION`` state of every step  |
| arm_actuation       | () str            | ``SceneConfig.arm_actuation`` of the env (the arm's |
|                     |                   | ctrl in mj_state: plugin target or motor torques)   |
| point_cloud_cameras | () str            | the cameras ``obs_point_cloud`` fuses, comma-joined |
|                     |                   | ("depth_front,depth_side"; "" without a cloud)      |
| is_success          | (T+1,) bool       | per step                                            |
| held                | (T+1, 2) bool     | per step, earlier objects still held                |
| obs_opposition      | (T+1, 4) float32  | observations                                        |
| obs_history         | (T+1, 8) float32  |                                                     |
| obs_qpos            | (T+1, 23) float32 |                                                     |
| obs_point_cloud     | (T+1, M, 3) f32   |                                                     |
| actions             | (T, 22) float32   |                                                     |
| rewards             | (T,) float32      |                                                     |
| reward_<part>       | (T,) float32      | what each part of ``rewards.PARTS`` added to reward |
| reward_raw_<term>   | (T,) float32      | each term's own value (``rewards.TERMS``)           |
| init_<field>        | see state.py      | stage > 1: the start state (:func:`state_arrays`)   |
| final_<field>       | see state.py      | successes of stages < 3: the next stage's start     |

``init_*``/``final_*`` are a :meth:`StageState.to_dict` with a prefix (``history``/``objects``
as unicode arrays). This module is the only reader and writer of these files.

Version 2 files predate ``point_cloud_cameras``: their clouds are the one-camera sensor of
manifest ``a858a4d7166e`` (``LEGACY_CAMERAS``), which :func:`episode_cameras` returns for them.
Version 1 (collected before the env reported reward contributions) stored each term's own value
as ``reward_<term>`` and no ``reward_clip``; :func:`read_episode` still reads it and renames
those arrays ``reward_raw_<term>`` (a version-1 file has no ``reward_<part>`` contributions).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from seqgrasp_env.npzio import atomic_savez, load_checked
from seqgrasp_env.rewards import PARTS, TERMS
from seqgrasp_env.spaces import ACTION_DIM, MAX_STAGES
from seqgrasp_env.state import StageState

EPISODE_FORMAT = 3
#: Versions this module reads (see the module docstring for versions 1 and 2).
READ_FORMATS = (1, 2, 3)
#: The cloud sensor of every file before version 3 (one camera, manifest a858a4d7166e).
LEGACY_CAMERAS = ("depth_front",)
_V1_REWARD_KEYS = frozenset(f"reward_{t}" for t in TERMS)
KIND = "SeqGrasp episode file"
#: Keys every episode file holds (a file lacking one is refused as foreign).
REQUIRED_KEYS = (
    "format",
    "stage",
    "object",
    "opposition",
    "success",
    "obs_opposition",
    "obs_history",
    "obs_qpos",
    "obs_point_cloud",
    "actions",
    "rewards",
)
#: Per-step arrays: everything else is the episode's header (read by :func:`read_header`).
_STEP_KEYS = ("mj_state", "is_success", "held", "actions", "rewards")
_STEP_PREFIXES = ("obs_", "reward_")
SEQUENCE_SEP = "->"


# ------------------------------------------------------------------------- OS sequences
def format_sequence(names: Iterable[str]) -> str:
    """OS names in grasp order as one string: ``["f4", "f2"] -> "f4->f2"`` (``[] -> ""``)."""
    return SEQUENCE_SEP.join(str(n) for n in names)


def parse_sequence(text) -> list[str]:
    """Inverse of :func:`format_sequence`: ``"f4->f2" -> ["f4", "f2"]``, ``"" -> []``."""
    return [h for h in str(text).split(SEQUENCE_SEP) if h]


# ------------------------------------------------------------------------- start states
def state_arrays(prefix: str, state: dict) -> dict[str, np.ndarray]:
    """A :meth:`StageState.to_dict` as prefixed ``.npz`` arrays (strings as unicode arrays)."""
    return {
        f"{prefix}{k}": np.array(list(v) if k in ("history", "objects") else v)
        for k, v in state.items()
    }


def state_dict(data: dict, prefix: str) -> dict:
    """The prefixed arrays of a loaded file as a plain state dict (unicode arrays as lists of
    ``str``, which h5py and :meth:`StageState.from_dict` both take); ``{}`` if there are none."""
    return {
        k[len(prefix) :]: ([str(x) for x in v] if v.dtype.kind == "U" else v)
        for k, v in data.items()
        if k.startswith(prefix)
    }


def read_state(data: dict, prefix: str) -> StageState:
    """Inverse of :func:`state_arrays` on a loaded ``.npz`` dict."""
    return StageState.from_dict(state_dict(data, prefix))


def final_state(data: dict) -> StageState | None:
    """The state a successful episode hands to the next stage; ``None`` for failures (and for
    stage 3, which has no successor)."""
    if not bool(data["success"]) or int(data["stage"]) >= MAX_STAGES:
        return None
    return read_state(data, "final_")


def episode_sequence(data: dict) -> list[str]:
    """The full OS sequence of an episode: its history, then its own OS."""
    return parse_sequence(data.get("history", "")) + [str(data["opposition"])]


# ------------------------------------------------------------------------------ layout
def stage_dir(root: str | Path, stage: int) -> Path:
    return Path(root) / f"stage{stage}"


def episode_path(root: str | Path, stage: int, name: str) -> Path:
    return stage_dir(root, stage) / f"{name}.npz"


def list_files(folder: str | Path) -> list[Path]:
    """The episode files of one stage folder, sorted by name (temporary files excluded)."""
    return sorted(Path(folder).glob("*.npz"))


def stage_files(root: str | Path, stage: int) -> list[Path]:
    """The episode files of ``<root>/stage<stage>/``, sorted by name."""
    return list_files(stage_dir(root, stage))


def done_names(root: str | Path, stage: int) -> set[str]:
    """Job ids with a file on disk in that stage (finished jobs)."""
    return {p.stem for p in stage_files(root, stage)}


# ------------------------------------------------------------------------------ writing
def _stack(obs_list: list[dict], key: str) -> np.ndarray:
    return np.stack([o[key] for o in obs_list]).astype(np.float32)


def episode_arrays(
    stage: int,
    obj: str,
    opposition: str,
    seed: int,
    traj: dict,
    final: StageState | None = None,
    init: dict | None = None,
) -> dict:
    """The file's arrays for one recorded expert episode (``traj`` as returned by
    ``seqgrasp_env.data.collect.record_expert_episode``)."""
    infos = traj["infos"]
    success = bool(infos[-1]["is_success"])
    keys = [f"reward_{p}" for p in PARTS] + [f"reward_raw_{t}" for t in TERMS]
    terms = {k: np.array([i[k] for i in infos[1:]], np.float32) for k in keys}
    held = np.zeros((len(infos), MAX_STAGES - 1), dtype=bool)
    for k, i in enumerate(infos):
        held[k, : len(i["held"])] = i["held"]
    arrays = dict(
        format=np.array(EPISODE_FORMAT),
        stage=np.array(stage),
        object=np.array(obj),
        opposition=np.array(opposition),
        history=np.array(format_sequence(infos[-1]["history"])),
        seed=np.array(seed),
        success=np.array(success),
        planner_error=np.array(traj["planner_error"]),
        mj_state=np.array(traj["states"]),
        arm_actuation=np.array(traj["arm_actuation"]),
        point_cloud_cameras=np.array(format_cameras(traj["point_cloud_cameras"])),
        is_success=np.array([i["is_success"] for i in infos]),
        held=held,
        obs_opposition=_stack(traj["observations"], "opposition"),
        obs_history=_stack(traj["observations"], "history"),
        obs_qpos=_stack(traj["observations"], "qpos"),
        obs_point_cloud=_stack(traj["observations"], "point_cloud"),
        actions=np.array(traj["actions"], np.float32).reshape(-1, ACTION_DIM),
        rewards=np.array(traj["rewards"], np.float32),
        **terms,
    )
    if final is not None:
        arrays.update(state_arrays("final_", final.to_dict()))
    if init is not None:
        arrays.update(state_arrays("init_", init))
    return arrays


def format_cameras(cameras) -> str:
    """Camera names as stored in episode files, Minari options and checkpoint metadata:
    comma-joined ("depth_front,depth_side"; "" for none)."""
    return ",".join(cameras)


def parse_cameras(text) -> tuple[str, ...]:
    """Inverse of :func:`format_cameras`; ``None`` (a record from before the cameras were
    stored) is the one-camera sensor of manifest a858a4d7166e, ``LEGACY_CAMERAS``."""
    if text is None:
        return LEGACY_CAMERAS
    return tuple(c for c in str(text).split(",") if c)


def episode_cameras(data: dict) -> tuple[str, ...]:
    """The cameras an episode's ``obs_point_cloud`` was rendered with (``LEGACY_CAMERAS`` for
    files before version 3, which did not record them)."""
    return parse_cameras(data.get("point_cloud_cameras"))


def write_episode(root: str | Path, stage: int, name: str, arrays: dict) -> Path:
    """Write one episode file atomically; returns its path."""
    path = episode_path(root, stage, name)
    atomic_savez(path, **arrays)
    return path


# ------------------------------------------------------------------------------ reading
def read_episode(path: str | Path, keep=None) -> dict[str, np.ndarray]:
    """Every array of one episode file (or those ``keep(name)`` selects). Corrupt, truncated,
    foreign (missing :data:`REQUIRED_KEYS`) or other-version files raise ValueError naming the
    file."""
    data = load_checked(path, KIND, REQUIRED_KEYS, "format", READ_FORMATS, keep=keep)
    return upgrade_reward_keys(data, int(data["format"]))


def upgrade_reward_keys(data: dict, version: int) -> dict:
    """Version-1 data (episode files, Minari infos) stored the raw term values as
    ``reward_<term>``: rename them ``reward_raw_<term>``; version 2 passes unchanged."""
    if version != 1:
        return data
    return {
        (f"reward_raw_{k[len('reward_') :]}" if k in _V1_REWARD_KEYS else k): v
        for k, v in data.items()
    }


def read_header(path: str | Path) -> dict[str, np.ndarray]:
    """The per-episode fields of a file (object, OS, history, seed, success, ``init_*``,
    ``final_*``, ...), without decompressing the per-step arrays; same checks and messages as
    :func:`read_episode` (a damaged per-step array is only found by a full read)."""
    return load_checked(
        path,
        KIND,
        REQUIRED_KEYS,
        "format",
        READ_FORMATS,
        keep=lambda k: k not in _STEP_KEYS and not k.startswith(_STEP_PREFIXES),
    )


def final_states(folder: str | Path) -> list[StageState]:
    """Final states of the successful episodes stored in a stage folder, in file-name order."""
    states = []
    for f in list_files(folder):
        st = final_state(read_header(f))
        if st is not None:
            states.append(st)
    return states
