"""Procedural robot models against the reference forward kinematics (tests/data, see its README)."""

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from seqgrasp_env.models import allegro, panda
from seqgrasp_env.models.scene import build_scene_spec
from seqgrasp_env.physics import ARM_HOME, HAND_HOME, Physics
from seqgrasp_env.task import HOME_HAND_POS, TOP_DOWN_QUAT

REF = Path(__file__).parent / "data"


def _load(name):
    path = REF / name
    if not path.exists():
        pytest.fail(f"reference file {path} is missing (it ships in tests/data)")
    return json.loads(path.read_text())


def test_allegro_fingertips_match_reference_fk():
    ref = _load("allegro_fk_reference.json")
    assert ref["joint_names"] == list(allegro.JOINT_NAMES)
    np.testing.assert_allclose(np.array(ref["joint_ranges"]), allegro.JOINT_RANGES, atol=1e-9)
    m = allegro.build_hand_only().compile()
    d = mujoco.MjData(m)
    assert len(ref["configurations"]) == 12
    for conf in ref["configurations"]:
        d.qpos[:] = conf["qpos"]
        mujoco.mj_kinematics(m, d)
        for f in ("ff", "mf", "rf", "th"):
            got = d.site(f"{f}_tip_centre").xpos
            want = np.array(conf["fingertips"][f]["tip_sphere_centre"])
            err = np.linalg.norm(got - want)
            assert err < 1e-3, f"{conf['label']} {f}: {err * 1e3:.3f} mm"


def test_panda_flange_matches_reference_fk():
    ref = _load("panda_fk_reference.json")
    m = panda.build_arm_only().compile()
    d = mujoco.MjData(m)
    confs = ref["configurations"] + ref["extra_configurations"]
    assert len(confs) == 13
    for conf in confs:
        d.qpos[:] = conf["qpos"]
        mujoco.mj_kinematics(m, d)
        pos = d.site("flange").xpos
        rot = d.site("flange").xmat.reshape(3, 3)
        want_rot = np.array(conf["flange"]["rotmat_rowmajor"]).reshape(3, 3)
        assert np.linalg.norm(pos - conf["flange"]["pos"]) < 1e-3, conf["label"]
        angle = np.arccos(np.clip((np.trace(rot.T @ want_rot) - 1) / 2, -1, 1))
        assert angle < 0.01, f"{conf['label']}: {angle:.4f} rad"


def test_panda_mass_matches_menagerie():
    m = panda.build_arm_only().compile()
    assert m.body_mass[1:].sum() == pytest.approx(16.692, abs=1e-3)


def test_home_pose_palm_faces_table_and_is_collision_free():
    p = Physics()
    p.configure_slots([None, None, None])
    p.set_robot(ARM_HOME, HAND_HOME)
    for s in range(3):
        p.park_slot(s)
    mujoco.mj_forward(p.model, p.data)
    pos, rot = p.hand_pose()
    np.testing.assert_allclose(pos, HOME_HAND_POS, atol=1e-4)
    # palm normal (palm +x) points down, fingers (palm +z) along +x
    np.testing.assert_allclose(rot[:, 0], [0, 0, -1], atol=1e-4)
    np.testing.assert_allclose(rot[:, 2], [1, 0, 0], atol=1e-4)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    assert abs(abs(np.dot(quat, TOP_DOWN_QUAT)) - 1) < 1e-6
    assert p.data.ncon == 0
    assert np.all(ARM_HOME >= panda.JOINT_RANGES[:, 0]) and np.all(
        ARM_HOME <= panda.JOINT_RANGES[:, 1]
    )


def test_scene_contact_settings():
    m = build_scene_spec().compile()
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == 10
    assert m.opt.timestep == 0.002
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.nu == 23 and m.nq == 7 + 16 + 3 * 7
