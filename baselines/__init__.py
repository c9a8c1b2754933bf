"""The paper's baselines on the method-neutral core (:mod:`modex_policies.core`).

* ``bc_rnn``: robomimic's BC-RNN (LSTM 2 x 400, sequence 10, GMM head with 5 modes) over the
  same observations as MoDex (the point cloud through a DP3 encoder trained jointly).
* ``ppo``: PPO from scratch with stable-baselines3 on the env's dense r_base.
* ``seqdiffuser``: SeqGrasp's grasp diffusion on privileged full object clouds, candidates ranked
  by MuJoCo checks, an OMPL RRTConnect arm path, then the scripted closure and lift.

Importing this package registers the baselines' methods (it imports no torch).
"""

from modex_policies.core.registry import Method, register_method

register_method(
    Method(
        "bc-rnn",
        "baselines.bc_rnn.policy:BCRNNPolicy",
        display_name="BC-RNN",
        description="robomimic BC-RNN (LSTM + GMM) on the point cloud, qpos, OS and history",
    )
)
register_method(
    Method(
        "ppo",
        "baselines.ppo.policy:PPOPolicy",
        display_name="PPO",
        description="PPO from scratch (stable-baselines3) on r_base",
    )
)
register_method(
    Method(
        "seqdiffuser",
        "baselines.seqdiffuser.policy:SeqDiffuserPolicy",
        display_name="SeqDiffuser",
        description="grasp diffusion on full object clouds + OMPL RRTConnect (privileged)",
    )
)
