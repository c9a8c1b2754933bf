"""SeqGrasp-v0: sequential multi-object dexterous grasping with a Franka Panda and an Allegro hand.

import gymnasium as gym
import seqgrasp_env  # registers SeqGrasp-v0
env = gym.make("SeqGrasp-v0", stage=1)
"""

import ctypes.util
import os
import sys


def display_available() -> bool:
    """Whether a window can be opened (an X11 or Wayland display on Linux; assumed elsewhere)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _default_gl_backend() -> None:
    """Without a display, pick an offscreen OpenGL backend for MuJoCo's renderer (EGL, else
    OSMesa), as Gymnasium's MuJoCo envs advise; an explicit MUJOCO_GL always wins. MuJoCo reads
    the variable when it is first imported, so this runs before anything imports mujoco."""
    if "MUJOCO_GL" in os.environ or display_available():
        return
    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"
    elif ctypes.util.find_library("OSMesa"):
        os.environ["MUJOCO_GL"] = "osmesa"


_default_gl_backend()

from seqgrasp_env.objects import CATALOGUE, OBJECT_NAMES  # noqa: E402,F401
from seqgrasp_env.opposition import OPPOSITION_SPACES, history_vector, os_vector  # noqa: E402,F401
from seqgrasp_env.registration import register_envs  # noqa: E402

__version__ = "0.1.0"

register_envs()
