"""SeqGrasp-v0: the Gymnasium environment (spaces, step order, rendering).

The physics lives in ``physics.py``, the task (set-up, observation, success, reward) in
``task.py``; this class only wires them into the Gymnasium API.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding

from seqgrasp_env import display_available
from seqgrasp_env.controller import OSCConfig, make_arm_controller
from seqgrasp_env.models.scene import SceneConfig
from seqgrasp_env.objects import OBJECT_NAMES, get_object
from seqgrasp_env.opposition import OPPOSITION_SPACES, os_name, validate_new_os
from seqgrasp_env.physics import Physics
from seqgrasp_env.pointcloud import PointCloudConfig, PointCloudSensor
from seqgrasp_env.registration import DEFAULT_HORIZON
from seqgrasp_env.rewards import PARTS, TERMS, RewardConfig
from seqgrasp_env.spaces import (  # noqa: F401  (POSITION_LOW/HIGH: re-exported)
    ACTION_DIM,
    MAX_STAGES,
    POSITION_HIGH,
    POSITION_LOW,
    QPOS_LIMIT,
    action_space,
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
    | target_mask   | (M,)   | only with ``target_mask=True`` (clutter): 1 on the target's points |

    Action (``Box(22,)``, float32, absolute targets in physical units):

    | index | meaning                                                      |
    |-------|--------------------------------------------------------------|
    | 0-2   | hand base (palm frame origin) position, world frame (m)      |
    | 3-5   | hand base orientation, axis-angle, world frame (rad)         |
    | 6-21  | Allegro joint targets: index 0-3, middle 4-7, ring 8-11, thumb 12-15 |

    Out-of-range actions are clipped (``info["action_clipped"]`` counts clipped entries);
    NaN/inf or a wrong shape raise ``ValueError``. Control runs at 20 Hz (``frame_skip`` = 25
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
    truncates, at once and with ``info["sim_unstable"] = True``, when the physics blows up. ``info["is_success"]``: target >= 10 cm above its resting height and in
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
        n_points: M.
        reward_config, osc_config, scene_config, point_cloud_config, placement_config:
            component configs (defaults: the paper's values, docs/design.md).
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
        width, height, camera: rendering settings.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 20}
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
        self._check_stage(stage)
        if horizon is not None:
            raise ValueError(
                f"horizon={horizon}: the stage horizon of SeqGrasp-v0 is gym.make's "
                f"max_episode_steps (default {self.DEFAULT_HORIZON}), e.g. "
                f"gym.make('SeqGrasp-v0', max_episode_steps={horizon}); a SeqGraspEnv built "
                "directly has no time limit (wrap it in gymnasium.wrappers.TimeLimit)"
            )
        if frame_skip < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} not in {self.metadata['render_modes']}")
        if render_mode == "human" and not display_available():
            raise RuntimeError(
                "render_mode='human' opens MuJoCo's viewer, which needs a display, and none is "
                "available (DISPLAY/WAYLAND_DISPLAY unset); use render_mode='rgb_array' to get "
                "frames offscreen"
            )
        self.default_stage = stage
        self.privileged_info = privileged_info
        self.default_os = None if opposition is None else os_name(opposition)
        self.frame_skip = frame_skip
        self.use_point_cloud = point_cloud
        self.render_mode = render_mode
        self.width, self.height, self.camera = width, height, camera
        self.init_state_bank_path = init_state_bank
        self._bank = None

        scene_config = scene_config or SceneConfig()
        if osc_config is not None:  # the in-model OSC takes its gains from the scene
            scene_config = dataclasses.replace(scene_config, osc=osc_config)
        self.physics = Physics(scene_config, _extra_object_specs(extra_objects))
        self.object_set = tuple(
            OBJECT_NAMES
            if object_set is None
            else (self.physics.object_spec(str(o)).name for o in object_set)
        )
        if not self.object_set:
            raise ValueError("object_set is empty: name at least one object to draw targets from")
        self.default_object = (
            None if object_name is None else self.physics.object_spec(str(object_name)).name
        )
        pc_cfg = point_cloud_config or PointCloudConfig(n_points=n_points)
        self.sensor = PointCloudSensor(self.physics.model, pc_cfg)
        self.reward_config = reward_config or RewardConfig()
        self.task = SeqGraspTask(
            self.physics, self.reward_config, self.sensor, placement_config or PlacementConfig()
        )
        p = self.physics
        self.controller = make_arm_controller(p, scene_config.osc)
        if frame_skip % self.controller.config.update_every:
            raise ValueError(
                f"frame_skip {frame_skip} is not a multiple of "
                f"OSCConfig.update_every {self.controller.config.update_every}"
            )
        self.dt = p.model.opt.timestep * frame_skip

        self.target_mask = bool(target_mask)
        self.observation_space = observation_space(pc_cfg.n_points, self.target_mask)
        self.action_space = action_space()
        self._action = np.zeros(ACTION_DIM)
        self._clipped_total = 0
        self._renderer = None
        self._viewer = None
        self._last_eval: dict | None = None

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
    @staticmethod
    def _check_stage(stage: int) -> None:
        if stage not in range(1, MAX_STAGES + 1):
            raise ValueError(
                f"stage must be one of {list(range(1, MAX_STAGES + 1))}, got {stage!r}"
            )

    def _init_state_bank(self):
        if self._bank is None:
            from seqgrasp_env.bank import InitStateBank

            self._bank = InitStateBank.load(self.init_state_bank_path)
        return self._bank

    def _parse_reset_options(self, options: dict[str, Any]) -> dict[str, Any]:
        """Check the reset options without touching any state (a bad option leaves the env as
        it was: the previous episode can go on, the next good reset works).

        Returns the fixed choices: ``stage``, ``opposition`` (name or None), ``object`` (name
        or None), ``init_state`` (StageState or None), ``history`` (tuple of OS names or None).
        """
        known = {"stage", "opposition", "object", "init_state", "history", "waiting", "table_state"}
        unknown = set(options) - known
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: {sorted(known)}")
        init_state = options.get("init_state")
        if init_state is not None and not isinstance(init_state, StageState):
            init_state = StageState.from_dict(init_state)
        stage = options.get(
            "stage", init_state.stage if init_state is not None else self.default_stage
        )
        self._check_stage(stage)
        if init_state is not None and init_state.stage != stage:
            raise ValueError(f"init_state starts stage {init_state.stage}, but stage={stage}")
        opposition = options.get("opposition", self.default_os)
        opposition = None if opposition is None else os_name(opposition)
        if opposition is not None and init_state is not None:
            validate_new_os(opposition, init_state.history)
        obj = options.get("object", self.default_object)
        obj = self.physics.object_spec(str(obj)).name if obj is not None else None
        history = options.get("history")
        if history is not None:
            history = tuple(os_name(h) for h in history)
            if init_state is not None:
                raise ValueError(
                    "reset options 'history' and 'init_state' exclude each other: "
                    "the init_state brings its own history"
                )
            if len(history) != stage - 1:
                raise ValueError(
                    f"history {list(history)} has {len(history)} grasps; stage "
                    f"{stage} starts after {stage - 1}"
                )
            for k, h in enumerate(history):
                validate_new_os(h, history[:k])
            if opposition is not None:
                validate_new_os(opposition, history)
        waiting = [self.physics.object_spec(str(o)).name for o in options.get("waiting", ())]
        if stage + len(waiting) > MAX_STAGES:
            raise ValueError(
                f"stage {stage} leaves room for {MAX_STAGES - stage} waiting objects, got {waiting}"
            )
        table_state = options.get("table_state")
        if table_state is not None:
            table_state = self._check_table_state(table_state, obj, waiting)
        return {
            "stage": stage,
            "opposition": opposition,
            "object": obj,
            "init_state": init_state,
            "history": history,
            "waiting": waiting,
            "table_state": table_state,
        }

    @staticmethod
    def _check_table_state(table_state: dict, obj: str | None, waiting: list[str]) -> dict:
        """The ``table_state`` option, checked before anything changes: poses and velocities
        of the target and the waiting objects (and, if it names them, the same objects)."""
        if obj is None:
            raise ValueError(
                "reset option 'table_state' continues a clutter scene: name the "
                "target with 'object' (the first of its objects)"
            )
        missing = {"object_qpos", "object_qvel"} - set(table_state)
        if missing:
            raise ValueError(f"table_state lacks {sorted(missing)}")
        k = 1 + len(waiting)
        qpos = np.asarray(table_state["object_qpos"], dtype=np.float64)
        qvel = np.asarray(table_state["object_qvel"], dtype=np.float64)
        if qpos.shape != (k, 7) or qvel.shape != (k, 6):
            raise ValueError(
                f"table_state needs object_qpos ({k}, 7) and object_qvel ({k}, 6) "
                f"for the target and the waiting objects, got {qpos.shape} and "
                f"{qvel.shape}"
            )
        if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
            raise ValueError("table_state holds NaN or inf")
        named = table_state.get("objects")
        if named is not None and list(named) != [obj, *waiting]:
            raise ValueError(
                f"table_state is of the objects {list(named)}, but the reset names "
                f"target {obj!r} and waiting {waiting}"
            )
        return {"object_qpos": qpos, "object_qvel": qvel}

    def _draw_episode(
        self, choice: dict[str, Any], rng: np.random.Generator
    ) -> tuple[int, str, str, StageState | None]:
        """Fill in what the options left open, drawing from ``rng``."""
        stage, opposition, init_state = choice["stage"], choice["opposition"], choice["init_state"]
        if stage > 1 and init_state is None:
            init_state = self._init_state_bank().sample(
                stage, rng, exclude_os=opposition, history=choice["history"]
            )
        history = init_state.history if init_state is not None else []
        if opposition is None:
            free = [k for k in OPPOSITION_SPACES if k not in history]
            opposition = free[int(rng.integers(len(free)))]
        validate_new_os(opposition, history)
        obj = choice["object"]
        if obj is None:
            obj = self.object_set[int(rng.integers(len(self.object_set)))]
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
        from seqgrasp_env.full_cloud import surface_samples, to_world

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
        choice = self._parse_reset_options(dict(options or {}))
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
            choice["waiting"],
            choice["table_state"],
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
            held = dict(zip(ep.objects[:-1], ev["held"].tolist()))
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
        if self.render_mode == "human":
            return self._render_human()
        if self._renderer is None:
            self._renderer = _offscreen_renderer(self.physics.model, self.height, self.width)
        r = self._renderer
        if self.render_mode == "depth_array":
            r.enable_depth_rendering()
        else:
            r.disable_depth_rendering()
        r.update_scene(self.physics.data, camera=self.camera)
        return r.render().copy()

    def _render_human(self) -> None:
        if self._viewer is None:
            import mujoco.viewer

            self._viewer = mujoco.viewer.launch_passive(self.physics.model, self.physics.data)
        self._viewer.sync()
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    def __getstate__(self) -> dict:
        """Pickle and ``copy.deepcopy`` state: everything but the renderer and the viewer (an
        OpenGL context and a window do not copy), which the copy opens again on its first
        ``render``. The simulation copies exactly (``Physics.__reduce__``)."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        state["_viewer"] = None
        return state

    def __copy__(self) -> SeqGraspEnv:
        """``copy.copy`` is a full copy, as ``copy.copy`` of a ``mujoco.MjData`` is: a shallow
        copy would share one simulation between two envs, each with its own episode record."""
        return copy.deepcopy(self)


def _extra_object_specs(extra_objects) -> tuple:
    """``extra_objects`` (held-out names, STL/OBJ paths or ``ObjectSpec``s) -> specs."""
    from seqgrasp_env.objects import OBJECTS, ObjectSpec

    if isinstance(extra_objects, (str, ObjectSpec)):
        raise ValueError(
            f"extra_objects must be a list of objects, got the single {extra_objects!r}"
        )
    specs = tuple(o if isinstance(o, ObjectSpec) else get_object(str(o)) for o in extra_objects)
    clash = [o.name for o in specs if o.name in OBJECTS]
    if clash:
        raise ValueError(
            f"extra_objects {clash} are training-catalogue objects, always in the model"
        )
    return specs


def _offscreen_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` with shadows and reflections off (they cost ~8x on a CPU renderer),
    or a clear error when no OpenGL context can be made (no display, MUJOCO_GL not set before
    mujoco was imported)."""
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as e:  # GLFW/EGL/OSMesa raise their own error types
        raise RuntimeError(
            f"offscreen rendering failed ({type(e).__name__}: {e}); MUJOCO_GL is "
            f"{os.environ.get('MUJOCO_GL')!r}. Without a display set MUJOCO_GL=egl (or osmesa) "
            "before mujoco is first imported; `import seqgrasp_env` does this itself when it "
            "is imported first"
        ) from e
    flags = renderer.scene.flags
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return renderer
