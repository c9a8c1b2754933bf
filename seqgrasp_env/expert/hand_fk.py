"""Fingertip forward kinematics in the palm frame, on a hand-only model (cached)."""

from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np

from seqgrasp_env.models.allegro import JOINT_RANGES, build_hand_only

_TIP_ORDER = ("th", "ff", "mf", "rf")  # FINGERS order: thumb, index, middle, ring


@lru_cache(maxsize=1)
def _hand_model() -> tuple[mujoco.MjModel, mujoco.MjData, np.ndarray]:
    model = build_hand_only().compile()
    data = mujoco.MjData(model)
    sites = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{f}_tip_centre")
                      for f in _TIP_ORDER])
    return model, data, sites


def fingertips_in_palm(hand_q: np.ndarray) -> np.ndarray:
    """(4, 3) fingertip sphere centres (thumb, index, middle, ring) in the palm frame."""
    model, data, sites = _hand_model()
    data.qpos[:] = np.clip(hand_q, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])
    mujoco.mj_kinematics(model, data)
    return data.site_xpos[sites].copy()


def link_centres_in_palm(hand_q: np.ndarray, finger: str) -> np.ndarray:
    """(4, 3) centres of a finger's proximal, medial, distal and tip collision geoms in the palm
    frame (``finger`` one of thumb, index, middle, ring)."""
    model, data, _ = _hand_model()
    data.qpos[:] = np.clip(hand_q, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])
    mujoco.mj_kinematics(model, data)
    pre = _TIP_ORDER[("thumb", "index", "middle", "ring").index(finger)]
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{pre}_{part}_collision")
           for part in ("proximal", "medial", "distal", "tip")]
    return data.geom_xpos[ids].copy()
