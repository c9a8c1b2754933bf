"""SeqGrasp-v0: the Gymnasium environment (spaces, step order, rendering).

The physics lives in ``physics.py``, the task (set-up, observation, success, reward) in
``task.py``; this class only wires them into the Gymnasium API.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding

from seqgrasp_env.bank import InitStateBank
from seqgrasp_env.controller import OSCConfig, make_arm_controller
from seqgrasp_env.full_cloud import surface_samples, to_world
from seqgrasp_env.models.scene import SceneConfig
from seqgrasp_env.objects import OBJECT_NAMES, extra_object_specs
from seqgrasp_env.opposition import OPPOSITION_SPACES, validate_new_os
from seqgrasp_env.physics import Physics
from seqgrasp_env.pointcloud import PointCloudConfig, PointCloudSensor
from seqgrasp_env.rendering import (
    RENDER_MODES,
    SceneRenderer,
    check_render_mode,
    check_render_size,
)
from seqgrasp_env.rendering import offscreen_renderer as _offscreen_renderer  # noqa: F401
from seqgrasp_env.reset_options import (
    ResetChoice,
    check_opposition,
    check_stage,
    parse_reset_options,
)
from seqgrasp_env.rewards import PARTS, TERMS, RewardConfig
from seqgrasp_env.spaces import (  # noqa: F401  (POSITION_LOW/HIGH: re-exported)
    ACTION_DIM,
    DEFAULT_HORIZON,
    POSITION_HIGH,
    POSITION_LOW,
    QPOS_LIMIT,
    action_space,
    observation_space,
)
from seqgrasp_env.state import StageState
from seqgrasp_env.task import PlacementConfig, SeqGraspTask, action_to_targets
from seqgrasp_env.validation import check_int, check_numeric_array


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
    | target_mask   | (M,)   | only with ``target_mask=True`` (clutter): 1 on the target's points |

    Action (``Box(22,)``, float32, absolute targets in physical units):

    | index | meaning                                                      |
    |-------|--------------------------------------------------------------|
    | 0-2   | hand base (palm frame origin) position, world frame (m)      |
    | 3-5   | hand base orientation, axis-angle, world frame (rad)         |
    | 6-21  | Allegro joint targets: index 0-3, middle 4-7, ring 8-11, thumb 12-15 |

    Out-of-range actions are clipped (``info["action_clipped"]`` counts clipped entries);
    NaN/inf or a wrong shape raise ``ValueError``, strings, bools or complex numbers
    ``TypeError``. Control runs at 20 Hz (``frame_skip`` = 25
    physics steps of 0.002 s); the OSC runs at every physics step, inside MuJoCo's step (the
    ``seqgrasp.osc`` actuator plugin; ``SceneConfig(arm_actuation="motor")`` runs the same law
    in Python instead).

    Reward: the paper's r_base (``seqgrasp_env.rewards``). ``info["reward_<part>"]`` is what each
    term contributed this step (0 for the branch not taken, penalties negative) plus
    ``reward_clip``, what the clip to [r_min, r_max] removed: they add up to the reward.
    ``info["reward_raw_<term>"]`` holds each term's own (unweighted, unclipped) value.

    Episode end: never terminated by the task (the paper re-evaluates success at every step).
    The stage horizon is ``gym.make``'s ``max_episode_steps`` (registered: 150 steps = 7.5 s),
    applied by Gymnasium's ``TimeLimit`` as in Gymnasium's MuJoCo envs; the env itself only
    truncates, at once and with ``info["sim_unstable"] = True``, when the physics blows up.
    ``info["is_success"]``: target >= 10 cm above its resting height and in
    contact with the hand, and every earlier object still held (``info["held"]``), the paper's
    definition. ``info["os_respected"]``: every part of the commanded OS touches the target and
    no other finger does (not part of success; it tells whether the grasp used f_i).

    Args:
        stage: default stage for ``reset`` (1..3).
        opposition: default OS name or vector; ``None`` draws one not in the history.
        object_name: default target object; ``None`` draws one from the catalogue.
        horizon: not an argument of the env: the horizon is ``max_episode_steps`` of
            ``gym.make`` (passing ``horizon`` raises ``ValueError`` saying so).
        point_cloud: compute the cloud (``False`` fills zeros; for speed studies).
        n_points: M, points per cloud (512).
        frame_skip: physics steps per control step (25: 20 Hz control at 0.002 s physics).
        reward_config: the reward's weights and clip (:class:`~seqgrasp_env.rewards.RewardConfig`).
        osc_config: the arm controller's gains (``OSCConfig``; robosuite's OSC_POSE defaults).
        scene_config: the model (``SceneConfig``: physics options, table, cameras, hand, arm
            actuation).
        point_cloud_config: the cloud sensor (``PointCloudConfig``; ``n_points`` when omitted).
        placement_config: where a new target is placed on the table (``PlacementConfig``).
            Every config's defaults are the paper's or its sources' values (docs/design.md).
        init_state_bank: path of an init-state bank ``.npz``; ``None`` uses the bundled one.
        privileged_info: add the full object clouds (:meth:`full_object_clouds`) to ``info`` as
            ``full_cloud_target`` / ``full_cloud_held`` (SeqDiffuser; off by default).
        extra_objects: objects beyond the training catalogue to build into the model: held-out
            names (``seqgrasp_env.unseen.UNSEEN_NAMES``) or STL/OBJ paths. Default none: the
            training model exactly.
        object_set: the names a reset draws the target from when ``object`` is not given
            (default: the 15 training objects; e.g. ``UNSEEN_NAMES`` for the held-out profile).
        target_mask: add the observation key ``target_mask`` (M,), 1 on the target's points:
            the clutter scene (reset option ``waiting``), where the cloud also holds objects
            that wait on the table for later stages. Off by default (the paper's observation).
        render_mode: ``"rgb_array"``, ``"depth_array"`` (offscreen; without a display
            ``import seqgrasp_env`` selects EGL or OSMesa when ``MUJOCO_GL`` is unset) or
            ``"human"`` (MuJoCo's passive viewer; needs a display).
        width: rendered image width in pixels.
        height: rendered image height in pixels.
        camera: the model camera to render (``"overview"``).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 20}
    #: Steps of one stage episode, registered as ``max_episode_steps`` of ``SeqGrasp-v0``.
    DEFAULT_HORIZON = DEFAULT_HORIZON

    def __init__(
        self,
        stage: int = 1,
        opposition: str | np.ndarray | None = None,
        object_name: str | None = None,
        horizon: int | None = None,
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
        privileged_info: bool = False,
        extra_objects: tuple[str, ...] | list[str] = (),
        object_set: tuple[str, ...] | list[str] | None = None,
        target_mask: bool = False,
        width: int = 480,
        height: int = 360,
        camera: str = "overview",
    ):
        super().__init__()
        _check_horizon(horizon)
        self.frame_skip = check_int(frame_skip, "frame_skip", 1)
        check_render_mode(render_mode)
        self.width, self.height = check_render_size(width, height)
        self.default_stage = check_stage(stage)
        self.privileged_info = privileged_info
        self.default_os = None if opposition is None else check_opposition(opposition)
        self.use_point_cloud = point_cloud
        self.render_mode, self.camera = render_mode, camera
        self.init_state_bank_path = init_state_bank
        self._bank = None
        scene_config = scene_config or SceneConfig()
        if osc_config is not None:  # the in-model OSC takes its gains from the scene
            scene_config = dataclasses.replace(scene_config, osc=osc_config)
        self.reward_config = reward_config or RewardConfig()
        self._build(
            scene_config,
            extra_objects,
            point_cloud_config or PointCloudConfig(n_points=n_points),
            placement_config or PlacementConfig(),
        )
        self._choose_objects(object_set, object_name)
        if render_mode in ("rgb_array", "depth_array"):
            check_render_size(width, height, self.physics.model)
        self.target_mask = bool(target_mask)
        self.observation_space = observation_space(self.sensor.config.n_points, self.target_mask)
        self.action_space = action_space()
        self._action = np.zeros(ACTION_DIM)
        self._clipped_total = 0
        self._scene_renderer = SceneRenderer(render_mode, self.width, self.height, camera)
        self._last_eval: dict | None = None

    def _build(
        self,
        scene_config: SceneConfig,
        extra_objects,
        pc_cfg: PointCloudConfig,
        placement: PlacementConfig,
    ) -> None:
        """The compiled scene, its point-cloud sensor, the task and the arm controller."""
        self.physics = Physics(scene_config, extra_object_specs(extra_objects))
        self.sensor = PointCloudSensor(self.physics.model, pc_cfg)
        self.task = SeqGraspTask(self.physics, self.reward_config, self.sensor, placement)
        self.controller = make_arm_controller(self.physics, scene_config.osc)
        if self.frame_skip % self.controller.config.update_every:
            raise ValueError(
                f"frame_skip {self.frame_skip} is not a multiple of "
                f"OSCConfig.update_every {self.controller.config.update_every}"
            )
        self.dt = self.physics.model.opt.timestep * self.frame_skip

    def _choose_objects(self, object_set, object_name) -> None:
        """The names a reset draws targets from, and the default target."""
        name = self.physics.object_spec
        self.object_set = tuple(
            OBJECT_NAMES if object_set is None else (name(str(o)).name for o in object_set)
        )
        if not self.object_set:
            raise ValueError("object_set is empty: name at least one object to draw targets from")
        self.default_object = None if object_name is None else name(str(object_name)).name

    @property
    def model(self) -> mujoco.MjModel:
        """The MuJoCo model (as ``MujocoEnv.model``); also ``physics.model``."""
        return self.physics.model

    @property
    def point_cloud_cameras(self) -> tuple[str, ...]:
        """The cameras the observation's point cloud fuses (a trained policy records them)."""
        return tuple(self.sensor.config.cameras)

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data (as ``MujocoEnv.data``); also ``physics.data``."""
        return self.physics.data

    # ------------------------------------------------------------------ helpers
    def _init_state_bank(self):
        if self._bank is None:
            self._bank = InitStateBank.load(self.init_state_bank_path)
        return self._bank

    def _parse_reset_options(self, options: Any) -> ResetChoice:
        """Check the reset options without touching any state (a bad option leaves the env as
        it was: the previous episode can go on, the next good reset works)."""
        defaults = ResetChoice(
            self.default_stage, self.default_os, self.default_object, None, None, [], None
        )
        return parse_reset_options(
            options, defaults, lambda name: self.physics.object_spec(name).name
        )

    def _draw_episode(
        self, choice: ResetChoice, rng: np.random.Generator
    ) -> tuple[int, str, str, StageState | None]:
        """Fill in what the options left open, drawing from ``rng``; the start state (given or
        drawn from the bank) is checked against the model."""
        stage, opposition, init_state = choice.stage, choice.opposition, choice.init_state
        if stage > 1 and init_state is None:
            init_state = self._init_state_bank().sample(
                stage, rng, exclude_os=opposition, history=choice.history
            )
        if init_state is not None:
            self.task.check_start_state(init_state)
        history = init_state.history if init_state is not None else []
        if opposition is None:
            free = [k for k in OPPOSITION_SPACES if k not in history]
            opposition = free[int(rng.integers(len(free)))]
        validate_new_os(opposition, history)
        obj = choice.object
        if obj is None:
            obj = self.object_set[int(rng.integers(len(self.object_set)))]
        return stage, opposition, obj, init_state

    def _validate_action(self, action) -> np.ndarray:
        return check_numeric_array(action, "action", self.action_space.shape)

    def _apply_targets(self, action: np.ndarray) -> None:
        pos, quat, hand = action_to_targets(action)
        self.controller.set_target(pos, quat)
        self.physics.data.ctrl[self.physics.hand_act] = hand

    def _simulate(self) -> bool:
        """Run ``frame_skip`` physics steps (one ``mj_step`` call with the in-model OSC);
        False if the state blew up."""
        if not self.controller.step(self.frame_skip):
            return False
        # MuJoCo resets a diverged state itself and counts a warning: checked once per step.
        return not self.physics.is_unstable()

    def _info(self, ev: dict, raw_points: int, clipped: int, unstable: bool) -> dict:
        ep = self.task.ep
        info = {
            "is_success": ev["is_success"],
            "held": ev["held"].copy(),
            "target_held": ev["target_held"],
            "os_respected": ev["os_respected"],
            "target_dz": ev["target_dz"],
            "lift_score": ev["lift_score"],
            "hand_table": ev["hand_table"],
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
        if self.target_mask or ep.waiting:
            info["waiting_objects"] = list(ep.waiting)
        for part, value in ev["contributions"].items():
            info[f"reward_{part}"] = value
        for term in TERMS:
            info[f"reward_raw_{term}"] = ev["terms"][term]
        return info

    def full_object_clouds(self, n_points: int = 1024, seed: int = 0) -> dict[str, np.ndarray]:
        """Privileged full point clouds of the target and the held objects, world frame:
        ``{"target": (n, 3), "held": (K, n, 3)}``, sampled from each object's true surface
        (:mod:`seqgrasp_env.full_cloud`; SeqDiffuser's input). Never part of the observation."""
        if self._last_eval is None:
            raise RuntimeError("call reset() before full_object_clouds()")
        ep, p = self.task.ep, self.physics
        clouds = []
        for slot, name in enumerate(ep.objects):
            # The samples are in the object's body frame (a primitive's geom sits at the body
            # origin; a mesh geom is re-expressed by MuJoCo in its inertia frame, its vertices
            # are given in the body frame): place them with the slot body's pose.
            b = int(p.slot_body[slot])
            samples = surface_samples(p.object_spec(name), n_points, seed)
            clouds.append(to_world(samples, p.data.xpos[b], p.data.xmat[b]))
        return {
            "target": clouds[-1],
            "held": np.stack(clouds[:-1]) if len(clouds) > 1 else np.zeros((0, n_points, 3)),
        }

    def _with_privileged(self, info: dict) -> dict:
        if self.privileged_info:
            clouds = self.full_object_clouds()
            info["full_cloud_target"], info["full_cloud_held"] = clouds["target"], clouds["held"]
        return info

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        choice = self._parse_reset_options(options)
        # Draw on a candidate generator (what ``super().reset(seed)`` would install, or a copy
        # of the current one): a draw the bank refuses leaves the env's RNG untouched too.
        if seed is not None:
            rng, rng_seed = seeding.np_random(seed)
        else:
            rng, rng_seed = copy.deepcopy(self.np_random), None
        stage, opposition, obj, init_state = self._draw_episode(choice, rng)
        self._np_random = rng
        if rng_seed is not None:
            self._np_random_seed = rng_seed
        self._last_eval = None  # from here on the previous episode is gone
        self._action = self.task.reset(
            self.np_random,
            stage,
            opposition,
            obj,
            init_state,
            choice.waiting,
            choice.table_state,
        )
        self._apply_targets(self._action)
        self._clipped_total = 0
        obs, raw = self.task.observe(self.np_random, self.use_point_cloud, self.target_mask)
        ev = self.task.evaluate()
        self._last_eval = ev
        return obs, self._with_privileged(self._info(ev, raw, 0, False))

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
        if unstable:
            obs = self._safe_observation()
            ev = dict(
                self._last_eval,
                reward=0.0,
                is_success=False,
                terms=dict.fromkeys(TERMS, 0.0),
                contributions=dict.fromkeys(PARTS, 0.0),
            )
            info = self._info(ev, 0, clipped, True)
            return obs, 0.0, False, True, info
        obs, raw = self.task.observe(self.np_random, self.use_point_cloud, self.target_mask)
        ev = self.task.evaluate()
        self._last_eval = ev
        return (
            obs,
            float(ev["reward"]),
            False,
            False,
            self._with_privileged(self._info(ev, raw, clipped, False)),
        )

    def _safe_observation(self) -> dict:
        """An in-space observation after a blow-up: no cloud, NaN joints replaced by zeros."""
        obs, _ = self.task.observe(
            self.np_random, with_point_cloud=False, target_mask=self.target_mask
        )
        q = np.nan_to_num(obs["qpos"], nan=0.0, posinf=0.0, neginf=0.0)
        obs["qpos"] = np.clip(q, -QPOS_LIMIT, QPOS_LIMIT).astype(np.float32)
        return obs

    def stage_state(self) -> StageState:
        """Export the current state as the start of the next stage.

        Raises:
            ValueError: the stage is not solved at this step (the target is not lifted and held
                with every earlier object still held): the state would list an object as held
                that the hand does not hold; or this is the last stage.
        """
        if self._last_eval is None:
            raise ValueError(
                "stage_state() needs a running episode: call reset() and solve the stage"
            )
        if not self._last_eval["is_success"]:
            ev, ep = self._last_eval, self.task.ep
            held = dict(zip(ep.objects[:-1], ev["held"].tolist(), strict=True))
            raise ValueError(
                f"stage {ep.stage} is not solved at this step (target {ep.objects[-1]} lifted "
                f"{ev['target_dz']:.3f} m of {self.reward_config.lift_height} m, in hand: "
                f"{ev['target_held']}, earlier objects held: {held or 'none'}): its state cannot "
                "start the next stage"
            )
        return self.task.stage_state(self._action)

    def table_state(self) -> dict:
        """The clutter scene's objects waiting on the table (``objects``) with their
        ``object_qpos`` / ``object_qvel``: with the next one as ``object``, the rest as
        ``waiting`` and this as ``table_state``, a reset from :meth:`stage_state` continues
        the scene (what SeqGrasp-Sequence-v0's clutter mode does at a hand-over)."""
        if self._last_eval is None:
            raise RuntimeError("call reset() before table_state()")
        return self.task.table_state()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        return self._scene_renderer.render(self.physics.model, self.physics.data)

    def close(self):
        self._scene_renderer.close()

    def __copy__(self) -> SeqGraspEnv:
        """``copy.copy`` is a full copy, as ``copy.copy`` of a ``mujoco.MjData`` is: a shallow
        copy would share one simulation between two envs, each with its own episode record."""
        return copy.deepcopy(self)


def _check_horizon(horizon) -> None:
    if horizon is not None:
        raise ValueError(
            f"horizon={horizon}: the stage horizon of SeqGrasp-v0 is gym.make's "
            f"max_episode_steps (default {DEFAULT_HORIZON}), e.g. "
            f"gym.make('SeqGrasp-v0', max_episode_steps={horizon}); a SeqGraspEnv built "
            "directly has no time limit (wrap it in gymnasium.wrappers.TimeLimit)"
        )
