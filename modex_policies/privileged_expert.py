"""The paper's expert (Algorithm 1) as a method of the zoo: the ceiling row of Table 1.

It is *privileged*: at the first step of a trial it reads the target's pose and size from the
simulator (``seqgrasp_env.expert.plan_for_env``), plans Pose(b, f_k) and then plays the
OSC-scripted phases (pre-grasp, approach, closure, lift, hold) as actions of the env's own
``Box(22)`` space, holding the last one to the end of the episode. No learned method sees that
state; it is evaluated under exactly the protocol and seeds the policies get.

The evaluation binds the env to the policy before each trial (``requires_env``); it runs on the
``pool`` backend only (the ``vector`` backend's envs live in other processes). A grasp the
planner refuses (e.g. both clamp fingers already hold earlier objects) holds the start pose, so
the trial fails; ``planner_error`` says why.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from modex_policies.core.interface import EnvPlannedPolicy, ObsDict
from seqgrasp_env.expert import ExecutorConfig, plan_for_env, scripted_actions


class PrivilegedExpert(EnvPlannedPolicy):
    """Algorithm 1's expert behind the zoo interface (one env at a time).

    Args:
        executor: timing of the scripted phases (default: the collector's).
    """

    def __init__(self, executor: ExecutorConfig | None = None):
        super().__init__()
        self.executor = executor or ExecutorConfig()
        self.planner_error = ""

    @property
    def trial_note(self) -> str:
        """What the evaluation writes to ``episodes.csv``'s ``note``: why no grasp was planned."""
        return f"planner_error: {self.planner_error}" if self.planner_error else ""

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        super().reset(env_ids)
        self.planner_error = ""

    def plan_trial(self, obs_batch: ObsDict) -> list[np.ndarray]:
        try:
            plan, start = plan_for_env(self._env)
        except ValueError as e:  # no grasp exists for this OS and history
            self.planner_error = str(e)
            return [self._env.unwrapped.task.ep.start_action.copy()]
        return scripted_actions(plan, start, self.executor)
