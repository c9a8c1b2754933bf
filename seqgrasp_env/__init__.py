"""SeqGrasp-v0: sequential multi-object dexterous grasping with a Franka Panda and an Allegro hand.

    import gymnasium as gym
    import seqgrasp_env  # registers SeqGrasp-v0
    env = gym.make("SeqGrasp-v0", stage=1)
"""

from gymnasium.envs.registration import register, registry

from seqgrasp_env.opposition import OPPOSITION_SPACES, history_vector, os_vector  # noqa: F401
from seqgrasp_env.objects import CATALOGUE, OBJECT_NAMES  # noqa: F401

__version__ = "0.1.0"

if "SeqGrasp-v0" not in registry:
    # A string entry point keeps the registration importable without building the model, and
    # lets Minari's recover_environment() find the env again.
    register(id="SeqGrasp-v0", entry_point="seqgrasp_env.env:SeqGraspEnv",
             max_episode_steps=None)
