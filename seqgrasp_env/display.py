"""Whether a window can be opened, and the offscreen OpenGL backend MuJoCo uses without one.

Standard library only: ``import seqgrasp_env`` runs :func:`default_gl_backend` before anything
imports mujoco, and the env's rendering asks :func:`display_available` without importing the
package's ``__init__`` (which registers the envs).
"""

from __future__ import annotations

import ctypes.util
import os
import sys


def display_available() -> bool:
    """Whether a window can be opened (an X11 or Wayland display on Linux; assumed elsewhere)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def default_gl_backend() -> None:
    """Without a display, pick an offscreen OpenGL backend for MuJoCo's renderer (EGL, else
    OSMesa), as Gymnasium's MuJoCo envs advise; an explicit MUJOCO_GL always wins. MuJoCo reads
    the variable when it is first imported, so this runs before anything imports mujoco."""
    if "MUJOCO_GL" in os.environ or display_available():
        return
    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"
    elif ctypes.util.find_library("OSMesa"):
        os.environ["MUJOCO_GL"] = "osmesa"
