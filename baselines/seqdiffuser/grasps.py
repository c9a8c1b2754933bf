"""SeqDiffuser's grasp: what its diffusion model generates, and the training grasps taken from
the expert collection.

A grasp is everything the scripted approach-closure-lift needs (a
:class:`~seqgrasp_env.expert.poses.GraspPlan`), relative to the target's full-cloud centroid c
(world axes; the table is world-aligned, so only the object's shape and yaw are in the cloud):

| slice   | dims | meaning                                                            |
|---------|------|--------------------------------------------------------------------|
| 0:3     | 3    | hand-base position at the grasp, minus c                           |
| 3:9     | 6    | hand-base rotation, its first two columns (6-D representation)     |
| 9:12    | 3    | pre-grasp position minus grasp position (the approach, reversed)   |
| 12:15   | 3    | hand-base position at the end of the closure minus grasp position  |
| 15:31   | 16   | hand joint targets on the approach (OS fingers open)               |
| 31:47   | 16   | hand joint targets at closure ("16 finger joints at closure")      |

Training grasps are read from the expert's episode files: the MuJoCo state of the first step
gives the objects' poses (their full clouds come from :mod:`seqgrasp_env.full_cloud`), and the
recorded actions at the executor's phase boundaries give the pre-grasp, grasp and closure
targets (:func:`phase_indices`, the collector's :class:`~seqgrasp_env.expert.ExecutorConfig`).

Shape glossary: N grasps; n points per object cloud; G = 47 grasp dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.expert import ExecutorConfig
from seqgrasp_env.expert.poses import GraspPlan
from seqgrasp_env.full_cloud import surface_samples, to_world
from seqgrasp_env.kinematics import axis_angle_to_quat, mat_to_quat, quat_to_axis_angle
from seqgrasp_env.npzio import atomic_savez, load_checked
from seqgrasp_env.opposition import os_name, os_names
from seqgrasp_env.spaces import HAND_DOF, MAX_STAGES

GRASP_DIM = 47
POS, ROT, APPROACH, CLOSE_SHIFT = slice(0, 3), slice(3, 9), slice(9, 12), slice(12, 15)
OPEN_Q, CLOSE_Q = slice(15, 15 + HAND_DOF), slice(15 + HAND_DOF, 15 + 2 * HAND_DOF)
#: Held objects' clouds are packed into one cloud of MAX_HELD * n points (see :func:`held_cloud`).
MAX_HELD = MAX_STAGES - 1
GRASPS_FORMAT = 1


#: The collector's executor settings (what the shipped expert collections were played with).
DEFAULT_EXECUTOR = ExecutorConfig()


def phase_indices(cfg: ExecutorConfig = DEFAULT_EXECUTOR) -> tuple[int, int, int]:
    """Action indices of the pre-grasp, grasp (end of approach) and closed targets in an
    expert trajectory played by :func:`seqgrasp_env.expert.scripted_actions` with ``cfg``."""
    pre = cfg.pregrasp_steps - 1
    at = pre + cfg.settle_steps + cfg.approach_steps
    closed = at + cfg.settle_steps + cfg.close_steps
    return pre, at, closed


def rot6d(mat: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (6,) its first two columns (Zhou et al. 2019's continuous 6-D form)."""
    m = np.asarray(mat, dtype=np.float64).reshape(3, 3)
    return np.concatenate([m[:, 0], m[:, 1]])


def rot6d_to_mat(r6: np.ndarray) -> np.ndarray:
    """(6,) -> (3, 3) by Gram-Schmidt (any 6-D vector with independent halves is valid)."""
    a, b = np.asarray(r6[:3], dtype=np.float64), np.asarray(r6[3:6], dtype=np.float64)
    x = a / max(np.linalg.norm(a), 1e-9)
    b = b - x * (x @ b)
    y = b / max(np.linalg.norm(b), 1e-9)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    return mat.reshape(3, 3)


def grasp_from_actions(
    pre: np.ndarray, at: np.ndarray, closed: np.ndarray, centroid: np.ndarray
) -> np.ndarray:
    """(G,) grasp vector from three env actions (pre-grasp, grasp, closed) of the expert."""
    g = np.zeros(GRASP_DIM)
    g[POS] = at[:3] - centroid
    g[ROT] = rot6d(_quat_to_mat(axis_angle_to_quat(at[3:6])))
    g[APPROACH] = pre[:3] - at[:3]
    g[CLOSE_SHIFT] = closed[:3] - at[:3]
    g[OPEN_Q] = at[6:]
    g[CLOSE_Q] = closed[6:]
    return g


@dataclass
class Grasp:
    """A decoded grasp in the world: poses as (pos, quat) and the two hand postures."""

    hand_pos: np.ndarray
    hand_quat: np.ndarray
    pre_pos: np.ndarray
    close_pos: np.ndarray
    open_q: np.ndarray
    close_q: np.ndarray

    def action(self, pos: np.ndarray, hand_q: np.ndarray) -> np.ndarray:
        """The env action (22,) with the hand base at ``pos`` in this grasp's orientation."""
        return np.concatenate([pos, quat_to_axis_angle(self.hand_quat), hand_q])

    def plan(self, opposition: str) -> GraspPlan:
        """The executor's plan: approach from the pre-grasp, close (moving to ``close_pos``)."""
        offset = self.hand_pos - self.pre_pos
        dist = float(np.linalg.norm(offset))
        approach = offset / dist if dist > 1e-9 else np.array([0.0, 0.0, -1.0])
        return GraspPlan(
            opposition=opposition,
            hand_pos=self.hand_pos.copy(),
            hand_quat=self.hand_quat.copy(),
            approach=approach,
            approach_distance=dist,
            open_q=self.open_q.copy(),
            close_q=self.close_q.copy(),
            close_pos=self.close_pos.copy(),
        )


def decode_grasp(g: np.ndarray, centroid: np.ndarray) -> Grasp:
    """(G,) grasp vector relative to ``centroid`` -> :class:`Grasp` in the world."""
    g = np.asarray(g, dtype=np.float64)
    if g.shape != (GRASP_DIM,) or not np.isfinite(g).all():
        raise ValueError(f"a grasp is a finite ({GRASP_DIM},) vector, got shape {g.shape}")
    pos = g[POS] + centroid
    quat = mat_to_quat(rot6d_to_mat(g[ROT]))
    return Grasp(
        hand_pos=pos,
        hand_quat=quat / np.linalg.norm(quat),
        pre_pos=pos + g[APPROACH],
        close_pos=pos + g[CLOSE_SHIFT],
        open_q=g[OPEN_Q].copy(),
        close_q=g[CLOSE_Q].copy(),
    )


def held_cloud(held: np.ndarray, n: int) -> np.ndarray:
    """(K, n, 3) held-object clouds (K <= MAX_HELD) -> one (MAX_HELD * n, 3) cloud.

    With one held object its points are repeated (a max-pooled PointNet feature does not
    change under repetition); with none the cloud is all zeros, i.e. the target's centroid (the
    grasp history tells the model the hand is empty)."""
    held = np.asarray(held, dtype=np.float64)
    if held.ndim != 3 or held.shape[1:] != (n, 3):
        raise ValueError(f"held clouds must be (K, {n}, 3) like the target's, got {held.shape}")
    if len(held) > MAX_HELD:
        raise ValueError(f"at most {MAX_HELD} held objects, got {len(held)}")
    if len(held) == 0:
        return np.zeros((MAX_HELD * n, 3))
    reps = -(-MAX_HELD // len(held))
    return np.concatenate([held] * reps)[:MAX_HELD].reshape(MAX_HELD * n, 3)


def subsample_condition(
    cond: dict, n_points: int, cloud_points: int, rng: np.random.Generator
) -> dict:
    """``n_points`` of the target cloud and of each held block of a :func:`grasp_condition`
    built on ``cloud_points`` per object (what :class:`GraspSet` does per training draw)."""
    out = dict(cond)
    out["target_cloud"] = cond["target_cloud"][rng.choice(cloud_points, n_points, replace=False)]
    blocks = cond["held_cloud"].reshape(MAX_HELD, cloud_points, 3)
    out["held_cloud"] = np.concatenate(
        [b[rng.choice(cloud_points, n_points, replace=False)] for b in blocks]
    )
    return out


def grasp_condition(clouds: dict[str, np.ndarray], opposition, history_vec: np.ndarray) -> dict:
    """Model inputs for one scene: full clouds (``{"target": (n, 3), "held": (K, n, 3)}``,
    world) centred on the target's centroid, the OS one-hot and the history vector."""
    target = np.asarray(clouds["target"], dtype=np.float64)
    c = target.mean(axis=0)
    n = len(target)
    return {
        "centroid": c,
        "target_cloud": (target - c).astype(np.float32),
        "held_cloud": (held_cloud(clouds["held"], n) - c * (len(clouds["held"]) > 0)).astype(
            np.float32
        ),
        "opposition": np.asarray(opposition, dtype=np.float32),
        "history": np.asarray(history_vec, dtype=np.float32),
    }


# ------------------------------------------------------------------------------ extraction
def _episode_clouds(physics, data: dict, n_points: int, seed: int) -> dict[str, np.ndarray]:
    """Full clouds of the episode's objects at its first step (held ones first, target last)."""

    held = [str(o) for o in data["init_objects"]] if "init_objects" in data else []
    objects = held + [str(data["object"])]
    physics.configure_slots(objects + [None] * (MAX_STAGES - len(objects)))
    mujoco.mj_setState(
        physics.model, physics.data, data["mj_state"][0], mujoco.mjtState.mjSTATE_INTEGRATION
    )
    mujoco.mj_kinematics(physics.model, physics.data)
    clouds = []
    for slot, name in enumerate(objects):
        b = int(physics.slot_body[slot])  # body frame, as SeqGraspEnv.full_object_clouds
        clouds.append(
            to_world(
                surface_samples(physics.object_spec(name), n_points, seed),
                physics.data.xpos[b],
                physics.data.xmat[b],
            )
        )
    return {
        "target": clouds[-1],
        "held": np.stack(clouds[:-1]) if held else np.zeros((0, n_points, 3)),
    }


#: The arrays of a grasp set, one row per successful expert episode.
GRASP_KEYS = (
    "target_cloud",
    "held_cloud",
    "opposition",
    "history",
    "grasp",
    "stage",
    "object",
    "sequence",
)


def _check_expert_actions(f: Path, acts: np.ndarray, cfg: ExecutorConfig, phases) -> None:
    """An expert trajectory of this ExecutorConfig dwells after each phase: the action at each
    phase index is held for settle_steps (a foreign or retimed file is refused)."""
    pre_i, at_i, closed_i = phases
    dwell_ok = len(acts) > closed_i + cfg.settle_steps and all(
        np.allclose(acts[i], acts[i + 1 : i + 1 + cfg.settle_steps])
        for i in (pre_i, at_i, closed_i)
    )
    if len(acts) != cfg.total_steps or not dwell_ok:
        raise ValueError(
            f"{f}: {len(acts)} actions without the executor's dwell after each "
            f"phase: not an expert trajectory of ExecutorConfig "
            f"({cfg.total_steps} steps)"
        )


def _grasp_row(physics, data: dict, n_points: int, phases) -> dict:
    """One training grasp: the episode's condition and the grasp of its expert actions."""

    pre_i, at_i, closed_i = phases
    acts = data["actions"]
    clouds = _episode_clouds(physics, data, n_points, seed=0)
    cond = grasp_condition(clouds, data["obs_opposition"][0], data["obs_history"][0])
    grasp = grasp_from_actions(acts[pre_i], acts[at_i], acts[closed_i], cond["centroid"])
    return {
        **{k: cond[k] for k in ("target_cloud", "held_cloud", "opposition", "history")},
        "grasp": grasp.astype(np.float32),
        "stage": int(data["stage"]),
        "object": str(data["object"]),
        "sequence": ef.format_sequence(ef.episode_sequence(data)),
    }


def extract_grasps(
    root: str | Path,
    n_points: int = 1024,
    stages=(1, 2, 3),
    cfg: ExecutorConfig = DEFAULT_EXECUTOR,
    progress: bool = False,
) -> dict:
    """Training grasps of every *successful* expert episode under the collection ``root``.

    Returns arrays: ``target_cloud`` (N, n, 3) and ``held_cloud`` (N, 2n, 3) float32 centred on
    the target's centroid, ``opposition`` (N, 4) (the env's finger indicator f_i), ``history``
    (N, 8), ``grasp`` (N, G) float32, ``stage`` (N,), ``object`` / ``sequence`` (N,) str.

    Raises:
        ValueError: no collection at ``root``, no successful episode, or an unreadable file.
    """
    import gymnasium as gym
    from tqdm import tqdm

    root = Path(root)
    files = [f for s in stages for f in ef.stage_files(root, s)]
    if not files:
        raise ValueError(
            f"no episode files under {root} (stages {list(stages)}); collect them "
            "with `sh scripts/collect_all.sh`"
        )
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    physics = env.unwrapped.physics  # the env's own model: the states were recorded on it
    phases = phase_indices(cfg)
    rows: dict[str, list] = {k: [] for k in GRASP_KEYS}
    for f in tqdm(files, disable=not progress, desc="grasps"):
        # The grasp needs the first state, the actions and the header: skip the clouds.
        data = ef.read_episode(
            f, keep=lambda k: not k.startswith(("obs_point", "reward_", "final_"))
        )
        if not bool(data["success"]):
            continue
        _check_expert_actions(f, data["actions"], cfg, phases)
        for k, v in _grasp_row(physics, data, n_points, phases).items():
            rows[k].append(v)
    env.close()
    if not rows["grasp"]:
        raise ValueError(f"no successful expert episode under {root}")
    return {
        k: np.stack(v) if k not in ("object", "sequence") else np.array(v) for k, v in rows.items()
    }


def save_grasps(path: str | Path, grasps: dict) -> None:

    atomic_savez(
        path, format=np.int64(GRASPS_FORMAT), kind=np.array("SeqDiffuser grasps"), **grasps
    )


def load_grasps(path: str | Path) -> dict:
    """A grasp file written by :func:`save_grasps`; a foreign or corrupt file raises ValueError."""

    data = load_checked(
        path,
        "SeqDiffuser grasps",
        ("grasp", "target_cloud", "held_cloud", "opposition", "history"),
        "format",
        (GRASPS_FORMAT,),
    )
    return {k: v for k, v in data.items() if k not in ("format", "kind")}


class GraspSet:
    """Training samples of the grasp diffusion model: ``len`` and ``batch(indices)``, what
    :class:`~modex_policies.core.training.BCTrainer` draws from.

    Each batch subsamples ``n_points`` of every stored cloud: the subsets are a pure function of
    the batch's first index and its length (a resumed run draws the same points).
    """

    def __init__(self, grasps: dict, n_points: int):
        self.g = grasps
        self.n_points = int(n_points)
        stored = self.g["target_cloud"].shape[1]
        if self.n_points > stored:
            raise ValueError(f"n_points {n_points} > the {stored} points stored per object")

    def __len__(self) -> int:
        return len(self.g["grasp"])

    def _subsample(self, cloud: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        idx = rng.choice(cloud.shape[0], self.n_points, replace=False)
        return cloud[idx]

    def batch(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        indices = np.asarray(indices)
        rng = np.random.default_rng([int(indices[0]), len(indices), 7])
        tc = np.stack([self._subsample(self.g["target_cloud"][i], rng) for i in indices])
        # Held clouds: subsample each of the MAX_HELD object blocks alike.
        stored = self.g["target_cloud"].shape[1]
        hc = np.stack(
            [
                np.concatenate(
                    [
                        self._subsample(blk, rng)
                        for blk in self.g["held_cloud"][i].reshape(MAX_HELD, stored, 3)
                    ]
                )
                for i in indices
            ]
        )
        return {
            "target_cloud": tc,
            "held_cloud": hc,
            "opposition": self.g["opposition"][indices],
            "history": self.g["history"][indices],
            "grasp": self.g["grasp"][indices],
        }


def describe(grasps: dict) -> str:
    """One line per stage and OS: how many training grasps."""
    lines = []
    for s in sorted(set(grasps["stage"].tolist())):
        m = grasps["stage"] == s
        per_os = dict.fromkeys(os_names(), 0)
        for v in grasps["opposition"][m]:
            per_os[os_name(v)] += 1
        lines.append(
            f"stage {s}: {int(m.sum())} grasps " + " ".join(f"{k}={v}" for k, v in per_os.items())
        )
    return "\n".join(lines)
