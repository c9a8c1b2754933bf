"""SeqGrasp-Robust-v0: SeqGrasp-v0 with what a real cell perturbs (the robustness profile).

The paper's case for RL fine-tuning is robustness and sim-to-real; this env measures it. Per
episode (drawn from the reset seed, so every method meets the same perturbations):

- **camera extrinsics**: each camera's points are reported through a camera pose that is off by
  a rotation of up to ``extrinsic_rot_deg`` about a random axis through that camera and a
  translation of up to ``extrinsic_trans`` (m), drawn per camera: a rigid error of what each
  camera sees, as mis-calibrated cameras give (two fused cameras then disagree);
- **object mass and friction**: every object in the scene (target and held) gets its mass (and
  inertia) and sliding friction scaled by factors uniform in ``1 +- mass_range`` /
  ``1 +- friction_range``;

and per step:

- **depth noise**: every point moves along the ray of the camera that saw it by
  N(0, ``depth_noise_std``) (m);
- **dropout**: each point is lost with probability ``dropout``; lost points are replaced by
  copies of kept ones, so the cloud keeps exactly M points like the sensor's own output;
- **action latency**: the action applied at step t is the one given at step t - ``latency``
  (the stage's start action before that).

An all-zero cloud (the sensor saw nothing) is left as it is. The wrapper changes nothing in
the nominal env: ``gym.make("SeqGrasp-v0")`` is untouched, and ``RobustnessConfig`` with every
range 0 is the identity (tested). Defaults: 2 mm depth noise, 10 % dropout, 2 cm / 2 deg
extrinsics, +-30 % mass and friction, one control step (50 ms) of latency.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from seqgrasp_env.env import SeqGraspEnv
from seqgrasp_env.registration import ROBUST_ENV_ID, ResetSafeEnvChecker  # noqa: F401
from seqgrasp_env.validation import check_int, check_real


@dataclass(frozen=True)
class RobustnessConfig:
    """Perturbation sizes (module docstring); 0 switches one off."""

    depth_noise_std: float = 0.002
    dropout: float = 0.10
    extrinsic_trans: float = 0.02
    extrinsic_rot_deg: float = 2.0
    mass_range: float = 0.30
    friction_range: float = 0.30
    latency: int = 1

    def __post_init__(self) -> None:
        for name in ("depth_noise_std", "extrinsic_trans", "extrinsic_rot_deg"):
            check_real(getattr(self, name), f"RobustnessConfig.{name}", low=0.0)
        for name in ("dropout", "mass_range", "friction_range"):
            check_real(getattr(self, name), f"RobustnessConfig.{name}", 0.0, 1.0, high_open=True)
        check_int(self.latency, "RobustnessConfig.latency (control steps)", 0)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis / np.linalg.norm(axis), angle)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


class RobustnessWrapper(gym.Wrapper):
    """Applies :class:`RobustnessConfig`'s perturbations to a SeqGrasp env (module docstring)."""

    def __init__(self, env: gym.Env, config: RobustnessConfig | None = None):
        super().__init__(env)
        self.config = config or RobustnessConfig()
        # Two streams: per-episode draws (physics, extrinsics) and per-step draws (cloud noise),
        # so switching one perturbation off or an empty cloud never shifts the other's draws.
        self._rng = np.random.default_rng()
        self._step_rng = np.random.default_rng()
        self._pending: list[np.ndarray] = []
        self._saved: dict[str, np.ndarray] | None = None
        self._cam_rot = [np.eye(3)]  # per camera of the cloud
        self._cam_shift = [np.zeros(3)]

    # ------------------------------------------------------------------ physics
    def _model_arrays(self) -> dict[str, np.ndarray]:
        """Copies of the model arrays the perturbation changes."""
        m = self.env.unwrapped.model
        return {
            "mass": m.body_mass.copy(),
            "inertia": m.body_inertia.copy(),
            "friction": m.geom_friction.copy(),
        }

    def _set_model_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        m = self.env.unwrapped.model
        m.body_mass[:] = arrays["mass"]
        m.body_inertia[:] = arrays["inertia"]
        m.geom_friction[:] = arrays["friction"]

    def _restore_physics(self) -> None:
        """Undo the last episode's mass / friction changes (before the next reset)."""
        if self._saved is None:
            return
        self._set_model_arrays(self._saved)
        self._saved = None

    def _perturb_physics(self) -> None:
        cfg, base = self.config, self.env.unwrapped
        m, d, p = base.model, base.data, base.physics
        self._saved = self._model_arrays()
        changed = False
        for s, g in enumerate(p.active_slot_geom):
            if g < 0:
                continue
            b = p.slot_body[s]
            if cfg.mass_range:
                k = 1 + self._rng.uniform(-cfg.mass_range, cfg.mass_range)
                m.body_mass[b] *= k
                m.body_inertia[b] *= k
                changed = True
            if cfg.friction_range:
                m.geom_friction[g, 0] *= 1 + self._rng.uniform(
                    -cfg.friction_range, cfg.friction_range
                )
        if changed:
            # mj_setConst recomputes the mass-derived constants but resets qpos to qpos0:
            # keep the episode's state.
            qpos, qvel = d.qpos.copy(), d.qvel.copy()
            mujoco.mj_setConst(m, d)
            d.qpos[:], d.qvel[:] = qpos, qvel
            mujoco.mj_forward(m, d)

    # ------------------------------------------------------------------ cloud
    def _draw_extrinsics(self) -> None:
        cfg = self.config
        self._cam_rot, self._cam_shift = [], []
        for _ in self.env.unwrapped.sensor.cameras:  # in camera order: one camera draws as before
            axis = self._rng.normal(size=3)
            angle = np.deg2rad(self._rng.uniform(-cfg.extrinsic_rot_deg, cfg.extrinsic_rot_deg))
            self._cam_rot.append(_rotation(axis, angle) if cfg.extrinsic_rot_deg else np.eye(3))
            direction = self._rng.normal(size=3)
            self._cam_shift.append(
                direction / np.linalg.norm(direction) * self._rng.uniform(0, cfg.extrinsic_trans)
            )

    def _camera_positions(self) -> np.ndarray:
        """(K, 3) world positions of the cloud's cameras."""
        base = self.env.unwrapped
        return np.array([base.data.cam_xpos[c.cam_id] for c in base.sensor.cameras])

    def perturb_cloud(self, cloud: np.ndarray) -> np.ndarray:
        """(M, 3) world-frame cloud (the sensor's last observation) -> the perturbed cloud
        (same shape, float32)."""
        cfg = self.config
        if not np.any(cloud):
            return cloud
        pts = cloud.astype(np.float64)
        which = np.maximum(self.env.unwrapped.sensor.last_point_cameras, 0).copy()  # (M,)
        positions = self._camera_positions()
        if cfg.depth_noise_std:
            ray = pts - positions[which]
            ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
            pts = pts + ray * self._step_rng.normal(0, cfg.depth_noise_std, (len(pts), 1))
        if cfg.dropout:
            keep = self._step_rng.random(len(pts)) >= cfg.dropout
            if keep.any() and not keep.all():
                kept = np.flatnonzero(keep)
                lost = np.flatnonzero(~keep)
                source = self._step_rng.choice(kept, size=len(lost))
                pts[lost], which[lost] = pts[source], which[source]
        for k, (rot, shift) in enumerate(zip(self._cam_rot, self._cam_shift, strict=True)):
            sel = which == k
            pts[sel] = (pts[sel] - positions[k]) @ rot.T + positions[k] + shift
        return pts.astype(np.float32)

    def _observation(self, obs: dict) -> dict:
        return {**obs, "point_cloud": self.perturb_cloud(obs["point_cloud"])}

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        # A reset the env refuses leaves its episode running: put the episode's perturbation
        # back (the refusal comes before the env rebuilds anything, so the model's derived
        # constants still belong to the perturbed masses).
        saved, perturbed = self._saved, self._model_arrays()
        self._restore_physics()
        try:
            obs, info = self.env.reset(seed=seed, options=options)
        except Exception:
            if saved is not None:
                self._set_model_arrays(perturbed)
                self._saved = saved
            raise
        if seed is not None:
            # The perturbations are a function of the episode seed: every method meets the same.
            episode, step = np.random.SeedSequence([int(seed), 0x0B0B]).spawn(2)
            self._rng, self._step_rng = np.random.default_rng(episode), np.random.default_rng(step)
        self._perturb_physics()
        self._draw_extrinsics()
        start = self.env.unwrapped.task.ep.start_action.astype(np.float32)
        self._pending = [start] * self.config.latency
        return self._observation(obs), info

    def step(self, action):
        # A bad action raises now, not ``latency`` steps later when it would be applied.
        self.env.unwrapped._validate_action(action)
        if self.config.latency:
            self._pending.append(np.array(action, dtype=np.float32))
            action = self._pending.pop(0)
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(obs), reward, terminated, truncated, info

    def close(self):
        self._restore_physics()
        super().close()


def make_robust_env(robustness: RobustnessConfig | dict | None = None, **kwargs: Any) -> gym.Env:
    """Entry point of ``SeqGrasp-Robust-v0``: SeqGraspEnv + RobustnessWrapper (reset-safe
    checker)."""
    if isinstance(robustness, dict):
        robustness = RobustnessConfig(**robustness)
    return ResetSafeEnvChecker(RobustnessWrapper(SeqGraspEnv(**kwargs), robustness))
