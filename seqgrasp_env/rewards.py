"""The paper's dense reward r_base (Eq. reward_base), one pure function per term.

    r_base = r_succ - lambda_ina * r_ina                      if lifted and all earlier held
             clip(r_grasp + r_maintain - r_avoid, r_min, r_max) otherwise

The paper fixes the structure and intent of each term but no numbers; the weights below are
this project's choices (README "Reward"). Each term is a pure function of plain arrays, is
tested on its own (tests/test_rewards.py) and can be switched off through :class:`RewardConfig`
(Table 2's ablations drop r_grasp / r_maintain). The env reports each term's value as
``info["reward_raw_<term>"]`` and what it contributed to this step's reward as
``info["reward_<term>"]`` (:func:`contributions`, plus ``reward_clip``): those add up to the
reward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TERMS: tuple[str, ...] = ("succ", "ina", "grasp", "maintain", "avoid")
#: What the reward is made of at a step: each term's signed contribution, plus ``clip``, what
#: the clip to [r_min, r_max] removed. ``info["reward_<part>"]`` reports them; they sum to the
#: reward.
PARTS: tuple[str, ...] = TERMS + ("clip",)


@dataclass(frozen=True)
class RewardConfig:
    """Weights and switches of the reward terms.

    Attributes:
        use_succ, use_ina, use_grasp, use_maintain, use_avoid: switch a term off (value 0).
        r_succ: constant reward at every step where the stage is solved.
        lambda_ina: weight of the idle-finger penalty inside the success branch.
        r_min, r_max: clip range of the pre-success reward.
        lift_height: lift (m) at which the normalised lift score h reaches 1 (paper: 10 cm).
        reach_scale: distance (m) at which the reach reward has fallen to ~24 % (1 - tanh(1)).
        w_reach, w_contact, w_lift: parts of r_grasp (approach, contact, lift progress).
        w_maintain: scale of r_maintain; maintain_scale: object drift (m) that halves it ~e^-1.
        w_table, w_near, w_off_os: parts of r_avoid; near_distance: hand-table clearance (m)
            below which the near-collision penalty ramps up.
    """

    use_succ: bool = True
    use_ina: bool = True
    use_grasp: bool = True
    use_maintain: bool = True
    use_avoid: bool = True
    r_succ: float = 5.0
    lambda_ina: float = 0.5
    r_min: float = -1.0
    r_max: float = 1.0
    lift_height: float = 0.10
    reach_scale: float = 0.05
    w_reach: float = 0.3
    w_contact: float = 0.3
    w_lift: float = 0.4
    w_maintain: float = 0.3
    maintain_scale: float = 0.02
    w_table: float = 0.5
    w_near: float = 0.2
    near_distance: float = 0.01
    w_off_os: float = 0.3

    def __post_init__(self) -> None:
        if self.r_min > self.r_max:
            raise ValueError(f"RewardConfig: r_min {self.r_min} > r_max {self.r_max}")
        for name in ("lift_height", "reach_scale", "maintain_scale", "near_distance"):
            if getattr(self, name) <= 0:
                raise ValueError(f"RewardConfig.{name} must be > 0")

    def enabled(self, term: str) -> bool:
        if term not in TERMS:
            raise ValueError(f"unknown reward term {term!r}; valid: {list(TERMS)}")
        return bool(getattr(self, f"use_{term}"))

    @classmethod
    def without(cls, *terms: str, **kwargs) -> RewardConfig:
        """A config with the named terms switched off, e.g. ``RewardConfig.without("grasp")``."""
        for t in terms:
            if t not in TERMS:
                raise ValueError(f"unknown reward term {t!r}; valid: {list(TERMS)}")
        return cls(**{f"use_{t}": False for t in terms}, **kwargs)


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` for one float (the terms run at every env step; numpy's scalar overhead is
    most of their cost). NaN stays NaN, as with ``np.clip``."""
    return min(max(float(x), lo), hi)


def lift_score(dz: float, lift_height: float = 0.10) -> float:
    """Normalised lift h in [0, 1]: target rise over its resting height / lift_height."""
    return _clip(dz / lift_height, 0.0, 1.0)


def reward_succ(r_succ: float) -> float:
    """r_succ: the constant success reward."""
    return float(r_succ)


def reward_ina(idle_q: np.ndarray, idle_q0: np.ndarray) -> float:
    """r_ina: mean absolute drift (rad) of idle-finger joints from their stage-start pose.

    Idle fingers are neither in f_i nor in h_{i-1}; no idle finger -> 0.
    """
    idle_q, idle_q0 = np.asarray(idle_q, float), np.asarray(idle_q0, float)
    if idle_q.size == 0:
        return 0.0
    return float(np.abs(idle_q - idle_q0).sum()) / idle_q.size


def reward_grasp(
    part_dist: np.ndarray,
    part_contact: np.ndarray,
    lift: float,
    reach_scale: float = 0.05,
    w_reach: float = 0.3,
    w_contact: float = 0.3,
    w_lift: float = 0.4,
) -> float:
    """r_grasp: the OS's hand parts approach and touch the target, and lift it.

    Args:
        part_dist: (P,) distance (m) of each active part (fingertip / palm) to the target surface.
        part_contact: (P,) bool, active part touches the target.
        lift: normalised lift score h in [0, 1]; counts only while an active part touches.
    """
    part_dist = np.maximum(np.asarray(part_dist, float), 0.0)
    part_contact = np.asarray(part_contact, bool)
    reach = float((1.0 - np.tanh(part_dist / reach_scale)).sum()) / part_dist.size
    n_contact = int(np.count_nonzero(part_contact))
    contact = n_contact / part_contact.size
    lifted = lift if n_contact else 0.0
    return w_reach * reach + w_contact * contact + w_lift * lifted


def reward_maintain(
    target_contact: bool,
    held: np.ndarray,
    drift: np.ndarray,
    w_maintain: float = 0.3,
    scale: float = 0.02,
) -> float:
    """r_maintain: earlier objects stay held and still while the new grasp touches the target.

    Active only when an active part touches the target; scaled by the fraction of earlier
    objects held and by exp(-drift / scale) of the least well-supported one (largest drift of
    an object relative to the hand since the stage began). No earlier object -> 0.

    Args:
        held: (K,) bool; drift: (K,) metres.
    """
    held, drift = np.asarray(held, bool), np.asarray(drift, float)
    if held.size == 0 or not target_contact:
        return 0.0
    return float(w_maintain * (np.count_nonzero(held) / held.size) * np.exp(-drift.max() / scale))


def reward_avoid(
    hand_table: bool,
    clearance: float,
    off_os_contact: bool,
    os_contact_made: bool,
    w_table: float = 0.5,
    w_near: float = 0.2,
    near_distance: float = 0.01,
    w_off_os: float = 0.3,
) -> float:
    """r_avoid (a penalty, subtracted): hand-table contact and near-contact, and the target
    touched by a finger outside f_i before any OS part has touched it.

    Args:
        hand_table: a hand geom touches the table.
        clearance: lowest hand point above the table (m).
        off_os_contact: a finger not in f_i touches the target now.
        os_contact_made: an OS part has touched the target earlier in this stage.
    """
    near = _clip((near_distance - clearance) / near_distance, 0.0, 1.0)
    off = bool(off_os_contact) and not bool(os_contact_made)
    return w_table * float(bool(hand_table)) + w_near * near + w_off_os * float(off)


def combine(terms: dict[str, float], solved: bool, cfg: RewardConfig) -> float:
    """r_base from the (already switched) term values and the success condition."""
    if solved:
        return terms["succ"] - cfg.lambda_ina * terms["ina"]
    return _clip(terms["grasp"] + terms["maintain"] - terms["avoid"], cfg.r_min, cfg.r_max)


def contributions(terms: dict[str, float], solved: bool, cfg: RewardConfig) -> dict[str, float]:
    """What each part of :data:`PARTS` adds to :func:`combine`'s reward: the branch that is not
    taken contributes 0, penalties enter with their sign and weight, and ``clip`` is the
    clipped reward minus the unclipped sum. The values add up to the reward (to rounding)."""
    out = dict.fromkeys(PARTS, 0.0)
    if solved:
        out["succ"] = float(terms["succ"])
        out["ina"] = -cfg.lambda_ina * float(terms["ina"])
        return out
    out["grasp"], out["maintain"] = float(terms["grasp"]), float(terms["maintain"])
    out["avoid"] = -float(terms["avoid"])
    unclipped = out["grasp"] + out["maintain"] + out["avoid"]
    out["clip"] = _clip(unclipped, cfg.r_min, cfg.r_max) - unclipped
    return out
