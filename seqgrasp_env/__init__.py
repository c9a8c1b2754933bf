"""SeqGrasp-v0: sequential multi-object dexterous grasping with a Franka Panda and an Allegro hand.

import gymnasium as gym
import seqgrasp_env  # registers SeqGrasp-v0
env = gym.make("SeqGrasp-v0", stage=1)
"""

from seqgrasp_env.display import default_gl_backend, display_available  # noqa: F401

default_gl_backend()

from seqgrasp_env.objects import CATALOGUE, OBJECT_NAMES  # noqa: E402,F401
from seqgrasp_env.opposition import OPPOSITION_SPACES, history_vector, os_vector  # noqa: E402,F401
from seqgrasp_env.registration import register_envs  # noqa: E402

__version__ = "1.0.0"

register_envs()
