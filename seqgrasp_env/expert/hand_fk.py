"""Fingertip and finger-link forward kinematics in the palm frame, on a hand-only model (cached)."""

from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np

from seqgrasp_env.models.allegro import JOINT_RANGES, build_hand_only
from seqgrasp_env.opposition import FINGERS

_TIP_ORDER = ("th", "ff", "mf", "rf")  # FINGERS order: thumb, index, middle, ring
_LINKS = ("proximal", "medial", "distal", "tip")


@lru_cache(maxsize=1)
def _hand_model() -> tuple[mujoco.MjModel, mujoco.MjData, np.ndarray]:
    model = build_hand_only().compile()
    data = mujoco.MjData(model)
    sites = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{f}_tip_centre") for f in _TIP_ORDER]
    )
    return model, data, sites


@lru_cache(maxsize=len(FINGERS))
def _link_geoms(finger: str) -> np.ndarray:
    model, _, _ = _hand_model()
    pre = _TIP_ORDER[FINGERS.index(finger)]
    return np.array(
        [
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{pre}_{part}_collision")
            for part in _LINKS
        ]
    )


def _posed(hand_q: np.ndarray) -> mujoco.MjData:
    """The hand-only model's data with its kinematics at ``hand_q`` (clipped to its ranges)."""
    model, data, _ = _hand_model()
    data.qpos[:] = np.clip(hand_q, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])
    mujoco.mj_kinematics(model, data)
    return data


def fingertips_in_palm(hand_q: np.ndarray) -> np.ndarray:
    """(4, 3) fingertip sphere centres (thumb, index, middle, ring) in the palm frame."""
    return _posed(hand_q).site_xpos[_hand_model()[2]].copy()


def link_centres_in_palm(hand_q: np.ndarray, finger: str) -> np.ndarray:
    """(4, 3) centres of a finger's proximal, medial, distal and tip collision geoms in the palm
    frame (``finger`` one of :data:`~seqgrasp_env.opposition.FINGERS`)."""
    return _posed(hand_q).geom_xpos[_link_geoms(finger)].copy()
