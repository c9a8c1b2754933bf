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
