"""SeqGrasp-Sequence-v0: the whole three-object task in one episode (sequential spawn or clutter).

One episode runs stages 1 -> 2 -> 3 of :class:`~seqgrasp_env.env.SeqGraspEnv`. When the current
grasp succeeds (target >= 10 cm up and in the hand, every earlier object held: the stage's
``is_success``) and has stayed so for ``hold_steps`` consecutive steps, the env exports the state
(:meth:`SeqGraspEnv.stage_state`) and starts the next stage from it: the grasped object joins
the history, the next target appears at a random pose on the table (the placement SeqGrasp-v0
uses for its banked stage-2/3 starts) and the next OS of the episode's sequence becomes f_i.
Each observation therefore means what it means in SeqGrasp-v0, and every trained policy runs
unchanged; a policy with internal state (an observation history, an action chunk) must be
reset when ``info["stage_advanced"]`` is True, as :func:`run_sequence` does.

Each stage has its own time budget (``stage_horizon`` steps, SeqGrasp-v0's 150). The episode
terminates with success once stage 3's grasp has held for ``hold_steps`` steps (all three
objects held and the last one lifted); it is truncated when a stage runs out of time or the
physics blows up. ``info`` adds:

| key               | meaning                                                             |
|-------------------|---------------------------------------------------------------------|
| sequence          | the episode's OS sequence (3 names)                                 |
| objects           | the episode's three target objects                                  |
| stage             | the stage being played (1..3)                                       |
| stages_completed  | grasps completed and handed over so far (0..3)                      |
| stage_steps       | steps spent in the current stage                                    |
| stage_advanced    | this step completed a stage and the observation is the next stage's |
| end_reason        | at the last step ``"success"``, ``"timeout"``, ``"sim_unstable"`` or  |
|                   | ``"handover_failed"`` (the next target found no free place), else None |

Reset options: ``sequence`` (three distinct OS names; default: drawn uniformly among the
feasible sequences of the evaluation protocol, :data:`seqgrasp_env.protocol.FEASIBLE_STAGE3`)
and ``objects`` (three catalogue names in grasp order; default: drawn per stage by the stage
env, or at reset in clutter mode).

Scene modes (``scene``):

* ``"sequential"`` (default): the next target appears on the table at the hand-over, as above.
* ``"clutter"``: all three objects are on the table at reset, clear of each other (the stage
  env's placement, reset option ``waiting``); at a hand-over the next target is the object
  already lying there, where it lies now (pushed or not), and the last one keeps waiting
  (:meth:`SeqGraspEnv.table_state`). The cloud then also shows the waiting objects, so the
  observation gains ``target_mask`` (M,), 1 on the target's points. Policies trained on
  SeqGrasp-v0's observation have never seen other objects in the cloud: evaluate them in
  sequential mode only (the privileged expert runs in both).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from seqgrasp_env.env import SeqGraspEnv
from seqgrasp_env.opposition import os_name, validate_new_os
from seqgrasp_env.protocol import FEASIBLE_STAGE3
from seqgrasp_env.registration import SEQUENCE_ENV_ID, ResetSafeEnvChecker
from seqgrasp_env.spaces import DEFAULT_HORIZON, MAX_STAGES
from seqgrasp_env.validation import check_mapping

#: Consecutive successful steps before a stage is handed over (0.5 s at 20 Hz): the grasp must
#: hold while the arm keeps lifting, not only touch 10 cm once.
DEFAULT_HOLD_STEPS = 10
END_REASONS = ("success", "timeout", "sim_unstable", "handover_failed")
SCENES = ("sequential", "clutter")


class SeqGraspSequenceEnv(gym.Env):
    """Stages 1 -> 2 -> 3 in one episode (module docstring).

    Args:
        stage_horizon: steps each stage may take (SeqGrasp-v0's ``max_episode_steps``, 150).
        hold_steps: consecutive successful steps that complete a stage (10).
        sequence: default OS sequence (three names); None draws a feasible one per episode.
        scene: ``"sequential"`` or ``"clutter"`` (module docstring).
        **stage_env_kwargs: passed to :class:`SeqGraspEnv` (point cloud, configs, render mode).
    """

    metadata = SeqGraspEnv.metadata

    def __init__(
        self,
        stage_horizon: int = DEFAULT_HORIZON,
        hold_steps: int = DEFAULT_HOLD_STEPS,
        sequence: list[str] | tuple[str, ...] | None = None,
        scene: str = "sequential",
        **stage_env_kwargs: Any,
    ):
        super().__init__()
        if stage_horizon < 1:
            raise ValueError(f"stage_horizon must be >= 1, got {stage_horizon}")
        if not 1 <= hold_steps <= stage_horizon:
            raise ValueError(
                f"hold_steps must be in 1..stage_horizon ({stage_horizon}), got {hold_steps}"
            )
        for key in ("stage", "opposition"):
            if key in stage_env_kwargs:
                raise ValueError(f"{key!r} is set per stage by the sequence; pass sequence=[...]")
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}; valid: {list(SCENES)}")
        if "target_mask" in stage_env_kwargs:
            raise ValueError("target_mask follows the scene (on in clutter mode); do not pass it")
        self.scene = scene
        self.stage_horizon, self.hold_steps = int(stage_horizon), int(hold_steps)
        self.default_sequence = None if sequence is None else self._check_sequence(sequence)
        self.stage_env = SeqGraspEnv(target_mask=scene == "clutter", **stage_env_kwargs)
        self.observation_space = self.stage_env.observation_space
        self.action_space = self.stage_env.action_space
        self.render_mode = self.stage_env.render_mode
        self._sequence: tuple[str, ...] = ()
        self._objects: list[str | None] = []
        self._stage = 0
        self._stage_steps = 0
        self._streak = 0
        self._completed = 0
        self._done = True

    # The stage env's simulator, for privileged methods (the expert, SeqDiffuser) that read
    # env.unwrapped.task / .physics, and for rendering.
    @property
    def task(self):
        return self.stage_env.task

    @property
    def physics(self):
        return self.stage_env.physics

    @property
    def model(self):
        return self.stage_env.model

    @property
    def data(self):
        return self.stage_env.data

    def full_object_clouds(self, n_points: int = 1024, seed: int = 0):
        """The stage env's privileged full object clouds (SeqDiffuser reads them)."""
        return self.stage_env.full_object_clouds(n_points, seed)

    @staticmethod
    def _check_sequence(sequence) -> tuple[str, ...]:
        seq = tuple(os_name(s) for s in sequence)
        if len(seq) != MAX_STAGES:
            raise ValueError(f"sequence must name {MAX_STAGES} OSes, got {list(seq)}")
        for k, o in enumerate(seq):
            validate_new_os(o, seq[:k])  # an OS cannot be used twice
        return seq

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = check_mapping(options, "reset options")
        unknown = set(options) - {"sequence", "objects"}
        if unknown:
            raise ValueError(
                f"unknown reset options {sorted(unknown, key=repr)}; valid: ['objects', 'sequence']"
            )
        super().reset(seed=seed)
        # The stage env's seed is drawn first, then the clutter scene's objects, then the
        # sequence: a seed gives the same objects and poses whether the sequence is passed in
        # or drawn.
        stage_seed = int(self.np_random.integers(2**62)) if seed is not None else None
        objects = list(options.get("objects") or [None] * MAX_STAGES)
        if len(objects) != MAX_STAGES:
            raise ValueError(f"objects must name {MAX_STAGES} objects, got {objects}")
        # Checked against the model now, not at a hand-over in the middle of step().
        objects = [
            None if o is None else self.stage_env.physics.object_spec(str(o)).name for o in objects
        ]
        if self.scene == "clutter":  # every object is on the table from the start; drawn
            pool = self.stage_env.object_set  # with replacement, as sequential spawn's stages
            objects = [
                o if o is not None else pool[int(self.np_random.integers(len(pool)))]
                for o in objects
            ]
        if "sequence" in options:
            sequence = self._check_sequence(options["sequence"])
        elif self.default_sequence is not None:
            sequence = self.default_sequence
        else:
            sequence = FEASIBLE_STAGE3[int(self.np_random.integers(len(FEASIBLE_STAGE3)))]
        first: dict[str, Any] = {"stage": 1, "opposition": sequence[0]}
        if self.scene == "clutter":
            first["waiting"] = objects[1:]
        if objects[0]:
            first["object"] = objects[0]
        obs, info = self.stage_env.reset(seed=stage_seed, options=first)
        self._sequence, self._objects = sequence, objects
        self._stage, self._stage_steps, self._streak, self._completed = 1, 0, 0, 0
        self._done = False
        return obs, self._info(info, advanced=False, end=None)

    def step(self, action):
        if self._done:
            raise RuntimeError("the sequence has ended: call reset()")
        obs, reward, _, truncated, info = self.stage_env.step(action)
        self._stage_steps += 1
        self._streak = self._streak + 1 if info["is_success"] else 0
        end, advanced = None, False
        if info.get("sim_unstable"):
            end = "sim_unstable"
        elif self._streak >= self.hold_steps:
            self._completed += 1
            if self._stage == MAX_STAGES:
                end = "success"
            else:
                try:
                    obs, info = self._next_stage()
                    advanced = True
                except RuntimeError as e:  # the next target found no free place on the table
                    end, info = "handover_failed", {**info, "handover_error": str(e)}
        elif self._stage_steps >= self.stage_horizon:
            end = "timeout"
        self._done = end is not None
        return (
            obs,
            float(reward),
            end == "success",
            end is not None and end != "success",
            self._info(info, advanced, end),
        )

    def _next_stage(self):
        state = self.stage_env.stage_state()
        table = self.stage_env.table_state() if self.scene == "clutter" else None
        self._stage += 1
        self._stage_steps, self._streak = 0, 0
        options: dict[str, Any] = {
            "init_state": state,
            "opposition": self._sequence[self._stage - 1],
        }
        if table is not None:  # the next target is the first waiting object, where it lies
            options.update(
                object=table["objects"][0], waiting=table["objects"][1:], table_state=table
            )
        elif self._objects[self._stage - 1]:
            options["object"] = self._objects[self._stage - 1]
        # No seed: the stage env continues its own generator, seeded at the episode's reset.
        return self.stage_env.reset(options=options)

    def _info(self, stage_info: dict, advanced: bool, end: str | None) -> dict:
        ep = self.stage_env.task.ep
        return {
            **stage_info,
            "sequence": list(self._sequence),
            "objects": (
                list(ep.objects)
                + list(ep.waiting)
                + [None] * (MAX_STAGES - len(ep.objects) - len(ep.waiting))
            ),
            "stage": self._stage,
            "stages_completed": self._completed,
            "stage_steps": self._stage_steps,
            "stage_advanced": advanced,
            "end_reason": end,
            "scene": self.scene,
        }

    def render(self):
        return self.stage_env.render()

    def close(self):
        self.stage_env.close()


def run_sequence(
    env: gym.Env,
    policy,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    on_step=None,
) -> dict[str, Any]:
    """Play one sequence episode with a zoo policy (``reset`` / ``act``); the policy is reset at
    the start and at each stage hand-over; a privileged policy is bound to ``env`` once (it
    reads the current stage's simulator through ``env.unwrapped``).

    Returns ``{"stages_completed", "success", "end_reason", "steps", "sequence", "objects"}``;
    ``on_step(obs, info)`` runs after every step (e.g. to render a frame)."""
    obs, info = env.reset(seed=seed, options=options)
    if getattr(policy, "requires_env", False):
        policy.bind(env)
    policy.reset()
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        steps += 1
        done = terminated or truncated
        if on_step is not None:
            on_step(obs, info)
        if info["stage_advanced"] and not done:
            policy.reset()
    return {
        "stages_completed": int(info["stages_completed"]),
        "success": info["end_reason"] == "success",
        "end_reason": info["end_reason"],
        "steps": steps,
        "sequence": info["sequence"],
        "objects": info["objects"],
    }


def make_sequence_env(**kwargs: Any) -> gym.Env:
    """Entry point of ``SeqGrasp-Sequence-v0`` (Gymnasium's passive checker, reset-safe)."""
    return ResetSafeEnvChecker(SeqGraspSequenceEnv(**kwargs))


__all__ = [
    "SEQUENCE_ENV_ID",
    "SeqGraspSequenceEnv",
    "run_sequence",
    "make_sequence_env",
    "DEFAULT_HOLD_STEPS",
    "END_REASONS",
    "SCENES",
]
