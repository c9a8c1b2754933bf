"""Procedural MuJoCo models (``mujoco.MjSpec``): Allegro hand, Franka Panda, table scene."""
