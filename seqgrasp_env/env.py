"""SeqGrasp-v0: the Gymnasium environment (spaces, step order, rendering).

The physics lives in ``physics.py``, the task (set-up, observation, success, reward) in
``task.py``; this class only wires them into the Gymnasium API.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from seqgrasp_env.controller import OperationalSpaceController, OSCConfig
from seqgrasp_env.models.scene import SceneConfig
from seqgrasp_env.objects import OBJECT_NAMES, get_object
from seqgrasp_env.opposition import OPPOSITION_SPACES, os_name, validate_new_os
from seqgrasp_env.physics import ARM_HOME, Physics
from seqgrasp_env.pointcloud import PointCloudConfig, PointCloudSensor
from seqgrasp_env.rewards import TERMS, RewardConfig
from seqgrasp_env.spaces import (  # noqa: F401  (POSITION_LOW/HIGH: re-exported)
    ACTION_DIM, MAX_STAGES, POSITION_HIGH, POSITION_LOW, QPOS_LIMIT, action_space,
    observation_space,
)
from seqgrasp_env.state import StageState
from seqgrasp_env.task import PlacementConfig, SeqGraspTask, action_to_targets


class SeqGraspEnv(gym.Env):
    """Sequential multi-object dexterous grasping: grasp the i-th object, keep the first i-1.

    A Franka Panda (7 DoF, torque-driven through an operational-space controller with gravity
    compensation) carries an Allegro right hand (16 DoF, position servos) above a table. One
    episode is one *stage* i in {1, 2, 3}: stage 1 starts at the home pose with one object on
    the table; stage i > 1 starts from the end of a successful stage i-1 (robot, held objects,
    grasp history), drawn from the init-state bank shipped with the package or passed with
    ``reset(options={"init_state": ...})``. The agent must grasp the new target with the
    commanded opposition space (OS) f_i and lift it 10 cm while every earlier object stays held.

    Observation (``Dict``, float32):

    | key           | shape  | meaning                                                        |
    |---------------|--------|----------------------------------------------------------------|
    | opposition    | (4,)   | f_i, OS of the current target, order [thumb, index, middle, ring] |
    | history       | (8,)   | h_{i-1}: OS vectors of earlier grasps, empty slots -1           |
    | qpos          | (23,)  | 7 Panda joint angles, then 16 Allegro joint angles (rad)        |
    | point_cloud   | (M, 3) | partial cloud of target + held objects, world frame (M = 512)   |

    Action (``Box(22,)``, float32, absolute targets in physical units):

    | index | meaning                                                      |
    |-------|--------------------------------------------------------------|
    | 0-2   | hand base (palm frame origin) position, world frame (m)      |
    | 3-5   | hand base orientation, axis-angle, world frame (rad)         |
    | 6-21  | Allegro joint targets: index 0-3, middle 4-7, ring 8-11, thumb 12-15 |

    Out-of-range actions are clipped (``info["action_clipped"]`` counts clipped entries);
    NaN/inf or a wrong shape raise ``ValueError``. Control runs at 20 Hz (``frame_skip`` = 25
    physics steps of 0.002 s); the OSC runs at every physics step.

    Reward: the paper's r_base (``seqgrasp_env.rewards``); each term in ``info["reward_<term>"]``.

    Episode end: never terminated by the task (the paper re-evaluates success at every step);
    truncated after ``horizon`` steps, or at once with ``info["sim_unstable"] = True`` if the
    physics blows up. ``info["is_success"]``: target >= 10 cm above its resting height and in
    contact with the hand, and every earlier object still held (``info["held"]``), the paper's
    definition. ``info["os_respected"]``: every part of the commanded OS touches the target and
    no other finger does (not part of success; it tells whether the grasp used f_i).

    Args:
        stage: default stage for ``reset`` (1..3).
        opposition: default OS name or vector; ``None`` draws one not in the history.
        object_name: default target object; ``None`` draws one from the catalogue.
        horizon: steps per stage before truncation.
        point_cloud: compute the cloud (``False`` fills zeros; for speed studies).
        n_points: M.
        reward_config, osc_config, scene_config, point_cloud_config, placement_config:
            component configs (defaults: the paper's values, docs/design.md).
        init_state_bank: path of an init-state bank ``.npz``; ``None`` uses the bundled one.
        render_mode: ``"rgb_array"`` or ``"depth_array"``.
        width, height, camera: rendering settings.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 20}

    def __init__(
        self,
        stage: int = 1,
        opposition: str | np.ndarray | None = None,
        object_name: str | None = None,
        horizon: int = 150,
        point_cloud: bool = True,
        n_points: int = 512,
        frame_skip: int = 25,
        reward_config: RewardConfig | None = None,
        osc_config: OSCConfig | None = None,
        scene_config: SceneConfig | None = None,
        point_cloud_config: PointCloudConfig | None = None,
        placement_config: PlacementConfig | None = None,
        init_state_bank: str | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        camera: str = "overview",
    ):
        super().__init__()
        self._check_stage(stage)
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if frame_skip < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} not in {self.metadata['render_modes']}")
        self.default_stage = stage
        self.default_os = None if opposition is None else os_name(opposition)
        self.default_object = None if object_name is None else get_object(object_name).name
        self.horizon = horizon
        self.frame_skip = frame_skip
        self.use_point_cloud = point_cloud
        self.render_mode = render_mode
        self.width, self.height, self.camera = width, height, camera
        self.init_state_bank_path = init_state_bank
        self._bank = None

        self.physics = Physics(scene_config or SceneConfig())
        pc_cfg = point_cloud_config or PointCloudConfig(n_points=n_points)
        self.sensor = PointCloudSensor(self.physics.model, pc_cfg)
        self.reward_config = reward_config or RewardConfig()
        self.task = SeqGraspTask(self.physics, self.reward_config, self.sensor,
                                 placement_config or PlacementConfig())
        p = self.physics
        self.controller = OperationalSpaceController(
            p.model, p.data, p.hand_site, p.arm_dof, p.arm_qpos, p.arm_torque_limit, ARM_HOME,
            osc_config or OSCConfig(),
        )
        if frame_skip % self.controller.config.update_every:
            raise ValueError(f"frame_skip {frame_skip} is not a multiple of "
                             f"OSCConfig.update_every {self.controller.config.update_every}")
        self.dt = p.model.opt.timestep * frame_skip

        self.observation_space = observation_space(pc_cfg.n_points)
        self.action_space = action_space()
        self._action = np.zeros(ACTION_DIM)
        self._elapsed = 0
        self._clipped_total = 0
        self._renderer = None
        self._last_eval: dict | None = None

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _check_stage(stage: int) -> None:
        if stage not in range(1, MAX_STAGES + 1):
            raise ValueError(f"stage must be one of {list(range(1, MAX_STAGES + 1))}, got {stage!r}")

    def _init_state_bank(self):
        if self._bank is None:
            from seqgrasp_env.bank import InitStateBank

            self._bank = InitStateBank.load(self.init_state_bank_path)
        return self._bank

    def _resolve_reset(self, options: dict[str, Any]) -> tuple[int, str, str, StageState | None]:
        known = {"stage", "opposition", "object", "init_state"}
        unknown = set(options) - known
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: {sorted(known)}")
        init_state = options.get("init_state")
        if init_state is not None and not isinstance(init_state, StageState):
            init_state = StageState.from_dict(init_state)
        stage = options.get("stage", init_state.stage if init_state is not None else self.default_stage)
        self._check_stage(stage)
        if init_state is not None and init_state.stage != stage:
            raise ValueError(f"init_state starts stage {init_state.stage}, but stage={stage}")
        opposition = options.get("opposition", self.default_os)
        opposition = None if opposition is None else os_name(opposition)
        obj = options.get("object", self.default_object)
        obj = get_object(obj).name if obj is not None else None
        rng = self.np_random
        if stage > 1 and init_state is None:
            init_state = self._init_state_bank().sample(stage, rng, exclude_os=opposition)
        history = init_state.history if init_state is not None else []
        if opposition is None:
            free = [k for k in OPPOSITION_SPACES if k not in history]
            opposition = free[int(rng.integers(len(free)))]
        validate_new_os(opposition, history)
        if obj is None:
            obj = OBJECT_NAMES[int(rng.integers(len(OBJECT_NAMES)))]
        return stage, opposition, obj, init_state

    def _validate_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.isfinite(a)).tolist()
            raise ValueError(f"action holds NaN or inf at indices {bad}")
        return a

    def _apply_targets(self, action: np.ndarray) -> None:
        pos, quat, hand = action_to_targets(action)
        self.controller.set_target(pos, quat)
        self.physics.data.ctrl[self.physics.hand_act] = hand

    def _simulate(self) -> bool:
        """Run ``frame_skip`` physics steps; False as soon as the state blows up."""
        p, ctrl = self.physics, self.controller
        m, d = p.model, p.data
        act = p.arm_act
        hold = ctrl.config.update_every - 1
        for _ in range(self.frame_skip // ctrl.config.update_every):
            mujoco.mj_step1(m, d)
            try:
                d.ctrl[act] = ctrl.compute_torque()
            except np.linalg.LinAlgError:  # singular inertia: the state is already garbage
                return False
            mujoco.mj_step2(m, d)
            if hold:
                mujoco.mj_step(m, d, hold)  # torque held (zero-order hold), stepped in C
        # MuJoCo resets a diverged state itself and counts a warning: checked once per step.
        return not p.is_unstable()

    def _info(self, ev: dict, raw_points: int, clipped: int, unstable: bool) -> dict:
        ep = self.task.ep
        info = {
            "is_success": ev["is_success"],
            "held": ev["held"].copy(),
            "target_held": ev["target_held"],
            "os_respected": ev["os_respected"],
            "target_dz": ev["target_dz"],
            "lift_score": ev["lift_score"],
            "stage": ep.stage,
            "opposition": ep.opposition,
            "history": list(ep.history),
            "object": ep.objects[-1],
            "held_objects": list(ep.objects[:-1]),
            "action_clipped": clipped,
            "action_clipped_total": self._clipped_total,
            "sim_unstable": unstable,
            "point_cloud_raw_points": raw_points,
        }
        for term in TERMS:
            info[f"reward_{term}"] = ev["terms"][term]
        return info

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        stage, opposition, obj, init_state = self._resolve_reset(dict(options or {}))
        self._action = self.task.reset(self.np_random, stage, opposition, obj, init_state)
        self._apply_targets(self._action)
        self._elapsed = 0
        self._clipped_total = 0
        obs, raw = self.task.observe(self.np_random, self.use_point_cloud)
        ev = self.task.evaluate()
        self._last_eval = ev
        return obs, self._info(ev, raw, 0, False)

    def step(self, action):
        if self._last_eval is None:
            raise RuntimeError("call reset() before step()")
        a = self._validate_action(action)
        low, high = self.action_space.low, self.action_space.high
        clipped = int(np.count_nonzero((a < low) | (a > high)))
        self._clipped_total += clipped
        a = np.clip(a, low, high)
        self._action = a
        self._apply_targets(a)
        unstable = not self._simulate()
        self._elapsed += 1
        if unstable:
            obs = self._safe_observation()
            ev = dict(self._last_eval, reward=0.0, is_success=False,
                      terms={t: 0.0 for t in TERMS})
            info = self._info(ev, 0, clipped, True)
            return obs, 0.0, False, True, info
        obs, raw = self.task.observe(self.np_random, self.use_point_cloud)
        ev = self.task.evaluate()
        self._last_eval = ev
        truncated = self._elapsed >= self.horizon
        return obs, float(ev["reward"]), False, truncated, self._info(ev, raw, clipped, False)

    def _safe_observation(self) -> dict:
        """An in-space observation after a blow-up: no cloud, NaN joints replaced by zeros."""
        obs, _ = self.task.observe(self.np_random, with_point_cloud=False)
        q = np.nan_to_num(obs["qpos"], nan=0.0, posinf=0.0, neginf=0.0)
        obs["qpos"] = np.clip(q, -QPOS_LIMIT, QPOS_LIMIT).astype(np.float32)
        return obs

    def stage_state(self) -> StageState:
        """Export the current state as the start of the next stage (after a success)."""
        return self.task.stage_state(self._action)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.physics.model, self.height, self.width)
            flags = self._renderer.scene.flags
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0  # shadows cost ~8x on a CPU renderer
            flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        r = self._renderer
        if self.render_mode == "depth_array":
            r.enable_depth_rendering()
        else:
            r.disable_depth_rendering()
        r.update_scene(self.physics.data, camera=self.camera)
        return r.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
