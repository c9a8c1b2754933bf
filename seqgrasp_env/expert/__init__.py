"""The paper's expert (Algorithm 1): heuristic grasp poses + OSC-scripted execution."""

from seqgrasp_env.expert.executor import ExecutorConfig, scripted_actions  # noqa: F401
from seqgrasp_env.expert.poses import GraspPlan, plan_grasp  # noqa: F401
from seqgrasp_env.expert.rollout import (  # noqa: F401
    execute,
    hold,
    plan_for_env,
    run_expert_episode,
    trial_succeeded,
)
