"""What the arm model and its controller share: the OSC gains and the home posture.

Below both ``seqgrasp_env.models`` (which bakes the gains and the posture into the
``seqgrasp.osc`` plugin instance) and ``seqgrasp_env.controller`` (which runs the same law in
Python), so neither imports the other. Users import :class:`OSCConfig` from
``seqgrasp_env.controller`` and ``ARM_HOME`` from ``seqgrasp_env.physics``, as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Home posture of the Panda's 7 joints: hand base (palm origin) at (0.50, 0, 0.30), palm facing
#: the table, fingers along +x. Found with damped-least-squares IK (tests/test_models.py
#: re-checks the pose). Also the OSC's null-space rest posture.
HOME_QPOS = (0.0, -0.171062, 0.0, -2.492887, 0.0, 2.321825, 0.0)
#: :data:`HOME_QPOS` as an array (``seqgrasp_env.physics.ARM_HOME``).
ARM_HOME = np.array(HOME_QPOS)


@dataclass(frozen=True)
class OSCConfig:
    """OSC gains. Defaults: robosuite OSC_POSE (kp 150, damping ratio 1)."""

    kp_pos: float = 150.0
    kp_ori: float = 150.0
    damping_ratio: float = 1.0
    kp_null: float = 10.0  #: null-space posture stiffness (robosuite's nullspace default)
    #: Largest pose error the controller acts on per evaluation (m, rad). Larger target jumps
    #: are approached at this error, which keeps torques bounded for far-away targets.
    max_pos_error: float = 0.15
    max_ori_error: float = 0.8
    #: Physics steps per OSC evaluation, torque held in between (the Python ``motor`` actuation
    #: only; the in-model plugin always runs at the simulation rate and refuses other values).
    #: 1 = at the simulation rate, as robosuite.
    update_every: int = 1

    def __post_init__(self) -> None:
        for name in ("kp_pos", "kp_ori", "damping_ratio", "max_pos_error", "max_ori_error"):
            if getattr(self, name) <= 0:
                raise ValueError(f"OSCConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.update_every < 1:
            raise ValueError(f"OSCConfig.update_every must be >= 1, got {self.update_every}")
        if self.kp_null < 0:
            raise ValueError(f"OSCConfig.kp_null must be >= 0, got {self.kp_null}")
