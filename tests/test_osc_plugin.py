"""The OSC as a MuJoCo actuator plugin (seqgrasp.osc): same torques as the Python OSC, same step
response, holds against gravity; the on-demand build is cached and fails loudly."""

import subprocess

import mujoco
import numpy as np
import pytest

from seqgrasp_env import native
from seqgrasp_env.controller import OperationalSpaceController, OSCConfig, PluginOSC
from seqgrasp_env.kinematics import axis_angle_to_quat, mat_to_quat
from seqgrasp_env.models.scene import SceneConfig
from seqgrasp_env.physics import ARM_HOME, HAND_HOME, Physics

MOTOR = SceneConfig(arm_actuation="motor")  # the Python-OSC reference model


def _plugin(osc: OSCConfig = OSCConfig()):  # noqa: B008  (frozen: immutable)
    p = Physics(SceneConfig(arm_actuation="osc_plugin", osc=osc))
    p.go_home()
    return p, PluginOSC(p.model, p.data, p.arm_act)


def _python_osc(p: Physics, osc: OSCConfig = OSCConfig()) -> OperationalSpaceController:  # noqa: B008
    return OperationalSpaceController(
        p.model, p.data, p.hand_site, p.arm_dof, p.arm_qpos, p.arm_torque_limit, ARM_HOME, osc
    )


def test_default_is_the_plugin_and_its_model_layout():
    assert SceneConfig().arm_actuation == "osc_plugin"
    assert Physics(MOTOR).model.nplugin == 0
    p, ctrl = _plugin()
    m = p.model
    assert m.nplugin == 1 and np.all(m.actuator_plugin[p.arm_act] == 0)
    np.testing.assert_array_equal(p.arm_torque_limit, [87, 87, 87, 87, 12, 12, 12])
    assert ctrl.config == OSCConfig()
    np.testing.assert_array_equal(ctrl.rest_posture, ARM_HOME)
    assert ctrl.site == p.hand_site
    # same state layout as the motor model (states can be moved between the two)
    st = mujoco.mjtState.mjSTATE_INTEGRATION
    assert mujoco.mj_stateSize(m, st) == mujoco.mj_stateSize(Physics(MOTOR).model, st)
    with pytest.raises(ValueError, match="arm_actuation"):
        SceneConfig(arm_actuation="position")


@pytest.mark.parametrize(
    "osc",
    [
        OSCConfig(),
        OSCConfig(
            kp_pos=210.5,
            kp_ori=95.0,
            damping_ratio=0.8,
            kp_null=4.0,
            max_pos_error=0.05,
            max_ori_error=0.3,
        ),
    ],
)
def test_plugin_torque_equals_python_torque(osc):
    """Same state, same target: the plugin's torque (mj_forward) is the Python law's."""
    p, plug = _plugin(osc)
    assert plug.config == osc
    py = _python_osc(p, osc)  # reads the same MjData: identical inputs
    m, d = p.model, p.data
    rng = np.random.default_rng(7)
    unsaturated = 0
    for k in range(12):
        d.qpos[p.arm_qpos] = ARM_HOME + rng.normal(0, 0.25, 7)
        d.qpos[p.hand_qpos] = HAND_HOME + rng.uniform(0, 0.5, 16)
        d.qvel[p.arm_dof] = rng.normal(0, 0.3 if k % 2 else 1.0, 7)
        d.qvel[p.hand_dof] = rng.normal(0, 0.5, 16)
        mujoco.mj_kinematics(m, d)
        far = k % 3 == 0  # beyond the error clipping
        pos = d.site_xpos[p.hand_site] + rng.normal(0, 0.3 if far else 0.01, 3)
        quat = np.zeros(4)
        mujoco.mju_mulQuat(
            quat,
            axis_angle_to_quat(rng.normal(0, 1.0 if far else 0.02, 3)),
            mat_to_quat(d.site_xmat[p.hand_site]),
        )
        py.set_target(pos, quat)
        plug.set_target(pos, quat)
        mujoco.mj_forward(m, d)
        want = py.compute_torque()
        got = plug.torque()
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-8 * np.abs(want).max())
        unsaturated += bool(np.all(np.abs(want) < p.arm_torque_limit))
        # MuJoCo applied exactly these torques to the arm joints
        np.testing.assert_array_equal(d.qfrc_actuator[p.arm_dof], got)
    assert unsaturated >= 4  # the comparison is not only of clipped values


def _run_step(p, substep, ctrl, seconds):
    errs = []
    for _ in range(int(round(seconds / p.model.opt.timestep))):
        substep()
        e = ctrl.pose_error()
        errs.append((np.linalg.norm(e[:3]), np.linalg.norm(e[3:])))
    return np.array(errs)


def test_step_target_converges_like_the_python_osc():
    pp, plug = _plugin()
    pm = Physics(MOTOR)
    pm.go_home()
    py = _python_osc(pm)
    pos0, rot0 = pp.hand_pose()
    target_pos = pos0 + np.array([0.06, -0.05, -0.06])  # 9.8 cm
    target_quat = np.zeros(4)
    mujoco.mju_mulQuat(
        target_quat, axis_angle_to_quat(np.deg2rad(30) * np.array([0, 0, 1.0])), mat_to_quat(rot0)
    )
    plug.set_target(target_pos, target_quat)
    py.set_target(target_pos, target_quat)

    def py_substep():
        mujoco.mj_step1(pm.model, pm.data)
        pm.data.ctrl[pm.arm_act] = py.compute_torque()
        mujoco.mj_step2(pm.model, pm.data)

    e_plug = _run_step(pp, lambda: mujoco.mj_step(pp.model, pp.data), plug, 1.5)
    e_py = _run_step(pm, py_substep, py, 1.5)
    assert e_plug[-1, 0] < 0.005 and np.rad2deg(e_plug[-1, 1]) < 3.0
    # same response: time to 90 % within a step, trajectories equal to rounding drift
    for j, e0 in ((0, np.linalg.norm(target_pos - pos0)), (1, np.deg2rad(30))):
        t_plug = np.flatnonzero(e_plug[:, j] <= 0.1 * e0)[0]
        t_py = np.flatnonzero(e_py[:, j] <= 0.1 * e0)[0]
        assert abs(t_plug - t_py) <= 1
    np.testing.assert_allclose(e_plug, e_py, atol=1e-7)
    # one control step as a single mj_step(m, d, 25) is the same as 25 single steps
    d2 = mujoco.MjData(pp.model)
    mujoco.mj_copyData(d2, pp.model, pp.data)
    mujoco.mj_step(pp.model, pp.data, 25)
    for _ in range(25):
        mujoco.mj_step(pp.model, d2)
    np.testing.assert_array_equal(pp.data.qpos, d2.qpos)


def test_hold_at_home_does_not_sag():
    p, plug = _plugin()
    pos0, rot0 = p.hand_pose()
    plug.set_target(pos0, mat_to_quat(rot0))
    sag = 0.0
    for _ in range(40):  # 2 s in control steps of 25 physics steps
        mujoco.mj_step(p.model, p.data, 25)
        sag = max(sag, np.linalg.norm(p.hand_pose()[0] - pos0))
    assert sag < 1e-3, f"sag {sag * 1e3:.3f} mm"


def test_bad_plugin_config_fails_at_compile():
    from seqgrasp_env.models.scene import build_scene_spec

    spec = build_scene_spec(SceneConfig(arm_actuation="osc_plugin"))
    spec.plugins[0].config = dict(spec.plugins[0].config, site="no_such_site")
    with pytest.raises(ValueError, match="plugin->init failed"):
        spec.compile()


# ---------------------------------------------------------------------- the on-demand build
def test_build_is_cached(tmp_path, monkeypatch):
    calls = []
    real_run = subprocess.run

    def counting_run(*a, **k):
        calls.append(a[0])
        return real_run(*a, **k)

    monkeypatch.setattr(native.subprocess, "run", counting_run)
    first = native.build(native.OSC_SOURCE, cache=tmp_path)
    assert first.exists() and first.parent == tmp_path and len(calls) == 1
    stamp = first.stat().st_mtime_ns
    second = native.build(native.OSC_SOURCE, cache=tmp_path)
    assert second == first and len(calls) == 1 and first.stat().st_mtime_ns == stamp
    assert [f.name for f in tmp_path.iterdir()] == [first.name]  # no temporary left behind
    # a changed source is a different cache entry
    src = tmp_path / "osc_plugin.c"
    src.write_text(native.OSC_SOURCE.read_text() + "\n// changed\n")
    assert native.library_path(src, tmp_path) != first
    # the process-wide loader is idempotent
    assert native.load_osc_plugin() == native.load_osc_plugin()


def test_broken_source_gives_a_clear_error(tmp_path):
    src = tmp_path / "osc_plugin.c"
    src.write_text(
        native.OSC_SOURCE.read_text().replace(
            "static int osc_nstate(", "static int osc_nstate(((", 1
        )
    )
    with pytest.raises(RuntimeError) as info:
        native.build(src, cache=tmp_path / "cache")
    msg = str(info.value)
    assert "failed" in msg and "command:" in msg and str(src) in msg and "error" in msg
    assert not any((tmp_path / "cache").iterdir())  # nothing half-written left in the cache


def test_missing_compiler_gives_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(RuntimeError, match="no-such-cc"):
        native.build(native.OSC_SOURCE, cache=tmp_path / "cache")
