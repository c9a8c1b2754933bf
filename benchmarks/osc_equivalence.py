"""The OSC as a MuJoCo actuator plugin against today's Python OSC: equivalence and speed.

Issue #8. Expert episodes are recorded on ``SeqGrasp-v0`` (stage 1 for every OS and a few
objects and seeds; stages 2 and 3 from the bundled init-state bank), then the same action
sequence is replayed from the same start state through two physics built here:

(a) ``arm_actuation="motor"``: today's Python :class:`OperationalSpaceController`, evaluated at
    the simulation rate exactly as ``SeqGraspEnv._simulate`` does (``mj_step1``, torques into
    ``ctrl``, ``mj_step2``, 25 times per control step);
(b) ``arm_actuation="osc_plugin"``: the ``seqgrasp.osc`` actuator plugin, one
    ``mj_step(m, d, 25)`` per control step.

Both apply an action the way the env does (clip to the action space, ``action_to_targets``,
hand joint targets into ``ctrl``) and evaluate the task after each step (the env's
``SeqGraspTask.evaluate`` on a copy of the env's task bound to the replay's physics). Printed
per case: RMS and max hand-base position (mm) and orientation (deg) difference between the two
trajectories (per control step), the expert's success under both, and a check that (a) is the
env's own trajectory (bit-identical final qpos). Then the rise time (time to 90 %) of a
9.8 cm / 30 deg target step and the hold sag at home, for both; and the speed of one control
step: plugin ``mj_step(m, d, 25)`` vs 25 raw ``mj_step`` of the motor model (the physics floor)
vs the Python loop, all three from the same states.

    python benchmarks/osc_equivalence.py [--seeds 2] [--objects sphere_m cylinder_m box_m]
                                         [--bank-cases 4] [--no-timing]

Issue goals: RMS <= 3 mm / 2 deg, rise time within 20 %.
"""

from __future__ import annotations

import argparse
import copy
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import seqgrasp_env  # noqa: E402,F401  (registers SeqGrasp-v0)
from seqgrasp_env.controller import OSCConfig, make_arm_controller  # noqa: E402
from seqgrasp_env.expert import run_expert_episode  # noqa: E402
from seqgrasp_env.kinematics import axis_angle_to_quat, mat_to_quat, orientation_error  # noqa: E402
from seqgrasp_env.models.scene import SceneConfig  # noqa: E402
from seqgrasp_env.opposition import OPPOSITION_SPACES  # noqa: E402
from seqgrasp_env.physics import Physics  # noqa: E402
from seqgrasp_env.spaces import action_space  # noqa: E402
from seqgrasp_env.task import action_to_targets  # noqa: E402

STATE = mujoco.mjtState.mjSTATE_INTEGRATION
FRAME_SKIP = 25
GOAL_POS_MM, GOAL_ORI_DEG, GOAL_RISE = 3.0, 2.0, 0.20


class Replay:
    """A physics with one arm actuation, stepped the way ``SeqGraspEnv`` steps its own."""

    def __init__(self, mode: str, osc: OSCConfig = OSCConfig()):
        self.mode = mode
        self.p = Physics(SceneConfig(arm_actuation=mode, osc=osc))
        p = self.p
        self.ctrl = make_arm_controller(p, osc)  # as SeqGraspEnv builds it
        space = action_space()
        self.low, self.high = space.low, space.high
        self.task = None
        self.state = np.zeros(mujoco.mj_stateSize(p.model, STATE))

    def start_from(self, env) -> None:
        """Copy the env's current (just reset) state, slot set-up and task bookkeeping."""
        base = env.unwrapped
        p = self.p
        p.configure_slots(list(base.physics.slot_objects))
        mujoco.mj_getState(base.physics.model, base.physics.data, self.state, STATE)
        mujoco.mj_setState(p.model, p.data, self.state, STATE)
        mujoco.mj_forward(p.model, p.data)
        # the env's task, rebound to this physics (no sensor: the cloud is not needed here)
        src = base.physics
        memo = {
            id(src): p,
            id(src.model): p.model,
            id(src.data): p.data,
            id(base.task.sensor): None,
        }
        self.task = copy.deepcopy(base.task, memo)
        if self.mode == "osc_plugin":  # ctrl holds the arm target, not the env's torques
            pos, quat, _ = action_to_targets(self.task.ep.start_action)
            self.ctrl.set_target(pos, quat)

    def apply(self, action) -> None:
        a = np.clip(np.asarray(action, dtype=np.float64), self.low, self.high)
        pos, quat, hand = action_to_targets(a)
        self.ctrl.set_target(pos, quat)
        self.p.data.ctrl[self.p.hand_act] = hand

    def simulate(self) -> bool:
        """One control step (``SeqGraspEnv._simulate``); False if the state blew up."""
        return self.ctrl.step(FRAME_SKIP) and not self.p.is_unstable()


def _pose(p: Physics) -> tuple[np.ndarray, np.ndarray]:
    pos, rot = p.hand_pose()
    return pos, mat_to_quat(rot)


def replay(r: Replay, env, actions, timer: Timer | None = None) -> dict:
    r.start_from(env)
    poses, ok, ev = [], True, None
    for a in actions:
        if timer is not None:
            timer.measure(r)
        r.apply(a)
        if not r.simulate():
            ok = False
            break
        ev = r.task.evaluate()
        poses.append(_pose(r.p))
    return {
        "poses": poses,
        "stable": ok,
        "success": bool(ok and ev is not None and ev["is_success"]),
        "qpos": r.p.data.qpos.copy(),
    }


class Timer:
    """Cost of one control step from the plugin replay's states: plugin, floor, Python loop.

    Each variant runs on its own MjData; the order of the three rotates from step to step so
    that cache effects (the replay itself has just run on another MjData) spread evenly."""

    def __init__(self):
        self.plugin = Replay("osc_plugin")
        self.floor = Replay("motor")
        self.python = Replay("motor")
        self.total = {"plugin": 0.0, "floor": 0.0, "python": 0.0}
        self.n = 0
        self._configured = None

    def measure(self, r: Replay) -> None:
        """Called with the plugin replay just before it applies the action of a step."""
        src = r.p
        objs = tuple(src.slot_objects)
        if objs != self._configured:
            for v in (self.plugin, self.floor, self.python):
                v.p.configure_slots(list(objs))
            self._configured = objs
        mujoco.mj_getState(src.model, src.data, r.state, STATE)
        torque = r.ctrl.torque()  # the arm torque the plugin applied last
        target = (r.ctrl.target_pos, r.ctrl.target_quat)

        def run_plugin():  # (i) one mj_step(m, d, 25) of the plugin model
            p = self.plugin.p
            mujoco.mj_setState(p.model, p.data, r.state, STATE)
            t0 = time.perf_counter()
            mujoco.mj_step(p.model, p.data, FRAME_SKIP)
            return time.perf_counter() - t0

        def run_floor():  # (ii) physics floor: 25 raw mj_step of the motor model, torque held
            p = self.floor.p
            mujoco.mj_setState(p.model, p.data, r.state, STATE)
            p.data.ctrl[p.arm_act] = torque
            t0 = time.perf_counter()
            for _ in range(FRAME_SKIP):
                mujoco.mj_step(p.model, p.data)
            return time.perf_counter() - t0

        def run_python():  # (iii) today's Python loop (SeqGraspEnv._simulate)
            v = self.python
            mujoco.mj_setState(v.p.model, v.p.data, r.state, STATE)
            v.p.data.ctrl[v.p.arm_act] = torque
            v.ctrl.set_target(*target)
            m, d, act, ctrl = v.p.model, v.p.data, v.p.arm_act, v.ctrl
            t0 = time.perf_counter()
            for _ in range(FRAME_SKIP):
                mujoco.mj_step1(m, d)
                d.ctrl[act] = ctrl.compute_torque()
                mujoco.mj_step2(m, d)
            return time.perf_counter() - t0

        runs = [("plugin", run_plugin), ("floor", run_floor), ("python", run_python)]
        k = self.n % 3
        for name, fn in runs[k:] + runs[:k]:
            self.total[name] += fn()
        self.n += 1


def compare(pa: list, pb: list) -> dict:
    n = min(len(pa), len(pb))
    if n == 0:
        return {"rms_mm": np.nan, "max_mm": np.nan, "rms_deg": np.nan, "max_deg": np.nan}
    dp = np.array([np.linalg.norm(pa[k][0] - pb[k][0]) for k in range(n)]) * 1e3
    do = np.rad2deg([np.linalg.norm(orientation_error(pa[k][1], pb[k][1])) for k in range(n)])
    return {
        "rms_mm": float(np.sqrt(np.mean(dp**2))),
        "max_mm": float(dp.max()),
        "rms_deg": float(np.sqrt(np.mean(do**2))),
        "max_deg": float(do.max()),
    }


def cases(seeds: int, objects: list[str], bank_cases: int) -> list[tuple[str, int, dict]]:
    out = []
    for os_ in OPPOSITION_SPACES:
        for obj in objects:
            for s in range(seeds):
                out.append((f"s1 {os_} {obj}", s, {"opposition": os_, "object": obj}))
    rng = np.random.default_rng(0)
    oss = list(OPPOSITION_SPACES)
    for stage in (2, 3):
        for k in range(bank_cases):
            os_ = oss[(k + stage) % len(oss)]
            obj = objects[int(rng.integers(len(objects)))]
            out.append(
                (
                    f"s{stage} {os_} {obj}",
                    100 + k,
                    {"stage": stage, "opposition": os_, "object": obj},
                )
            )
    return out


# ------------------------------------------------------------------ step response and hold
def _substep(r: Replay) -> None:
    p = r.p
    if r.mode == "motor":
        mujoco.mj_step1(p.model, p.data)
        p.data.ctrl[p.arm_act] = r.ctrl.compute_torque()
        mujoco.mj_step2(p.model, p.data)
    else:
        mujoco.mj_step(p.model, p.data)


def step_response(mode: str, seconds: float = 2.0) -> dict:
    """The test_controller step (9.8 cm, 30 deg about world z) from home: errors per substep."""
    r = Replay(mode)
    r.p.go_home()
    pos0, quat0 = _pose(r.p)
    target_pos = pos0 + np.array([0.06, -0.05, -0.06])
    turn = axis_angle_to_quat(np.deg2rad(30) * np.array([0.0, 0.0, 1.0]))
    target_quat = np.zeros(4)
    mujoco.mju_mulQuat(target_quat, turn, quat0)
    r.ctrl.set_target(target_pos, target_quat)
    n = int(round(seconds / r.p.model.opt.timestep))
    ep, eo, traj = np.zeros(n), np.zeros(n), []
    for k in range(n):
        _substep(r)
        pos, quat = _pose(r.p)
        traj.append((pos, quat))
        ep[k] = np.linalg.norm(target_pos - pos)
        eo[k] = np.linalg.norm(orientation_error(target_quat, quat))
    dt = r.p.model.opt.timestep
    e0p, e0o = np.linalg.norm(target_pos - pos0), np.deg2rad(30)

    def t90(e, e0):
        hit = np.flatnonzero(e <= 0.1 * e0)
        return float((hit[0] + 1) * dt) if len(hit) else np.nan

    return {
        "t90_pos": t90(ep, e0p),
        "t90_ori": t90(eo, e0o),
        "final_mm": ep[-1] * 1e3,
        "final_deg": np.rad2deg(eo[-1]),
        "traj": traj,
    }


def hold_sag(mode: str, seconds: float = 2.0) -> float:
    r = Replay(mode)
    r.p.go_home()
    pos0, quat0 = _pose(r.p)
    r.ctrl.set_target(pos0, quat0)
    sag = 0.0
    for _ in range(int(round(seconds / r.p.model.opt.timestep))):
        _substep(r)
        sag = max(sag, float(np.linalg.norm(r.p.hand_pose()[0] - pos0)))
    return sag * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2, help="stage-1 seeds per OS and object")
    parser.add_argument("--objects", nargs="+", default=["sphere_m", "cylinder_m", "box_m"])
    parser.add_argument("--bank-cases", type=int, default=4, help="cases each at stages 2, 3")
    parser.add_argument("--no-timing", action="store_true", help="skip the speed measurement")
    args = parser.parse_args()

    env = gym.make("SeqGrasp-v0", point_cloud=False)  # the cloud does not touch the physics
    ra, rb = Replay("motor"), Replay("osc_plugin")
    timer = None if args.no_timing else Timer()
    rows = []
    print(
        "hand-base pose, plugin vs Python OSC replay of the same expert actions, per control "
        "step; success = is_success at the end (env run / Python replay / plugin replay)"
    )
    print(
        f"{'case':<22}{'seed':>5}{'steps':>6}{'RMS mm':>10}{'max mm':>10}{'RMS deg':>10}"
        f"{'max deg':>10}  {'env':>4} {'py':>4} {'plug':>4}  py==env"
    )
    for name, seed0, options in cases(args.seeds, args.objects, args.bank_cases):
        res = None
        for seed in range(seed0, seed0 + 5 * 1000, 1000):  # a start the expert can plan for
            try:
                res = run_expert_episode(env, seed, options, record=True)
                break
            except ValueError as e:  # e.g. "f3: both clamp fingers hold earlier objects"
                print(f"{name:<22}{seed:>5}  no expert plan ({e}); next seed")
        if res is None:
            continue
        actions = res["trajectory"]["actions"]
        env.reset(seed=seed, options=options)
        a = replay(ra, env, actions)
        env.reset(seed=seed, options=options)
        b = replay(rb, env, actions, timer)
        env_q = res["trajectory"]["observations"][-1]["qpos"]
        # the replay of the env's own actuation must reproduce the env's trajectory exactly
        own = a if env.unwrapped.physics.arm_actuation == ra.mode else b
        same = bool(np.array_equal(own["qpos"][ra.p.robot_qpos_ids].astype(np.float32), env_q))
        c = compare(a["poses"], b["poses"])
        rows.append(
            dict(
                c,
                name=name,
                env=res["success"],
                a=a["success"],
                b=b["success"],
                same=same,
                stable=b["stable"],
            )
        )
        yn = lambda v: "yes" if v else "no"  # noqa: E731
        print(
            f"{name:<22}{seed:>5}{len(actions):>6}{c['rms_mm']:>10.2e}{c['max_mm']:>10.2e}"
            f"{c['rms_deg']:>10.2e}{c['max_deg']:>10.2e}  {yn(res['success']):>4} "
            f"{yn(a['success']):>4} {yn(b['success']):>4}  {yn(same)}"
            + ("" if b["stable"] else "  plugin run UNSTABLE")
        )
    env_actuation = env.unwrapped.physics.arm_actuation
    env.close()

    rms_mm = np.array([r["rms_mm"] for r in rows])
    rms_deg = np.array([r["rms_deg"] for r in rows])
    print(
        f"\nall {len(rows)} cases: RMS position {np.nanmean(rms_mm):.2e} mm mean, "
        f"{np.nanmax(rms_mm):.2e} mm worst (goal <= {GOAL_POS_MM}); RMS orientation "
        f"{np.nanmean(rms_deg):.2e} deg mean, {np.nanmax(rms_deg):.2e} deg worst "
        f"(goal <= {GOAL_ORI_DEG}); max position {max(r['max_mm'] for r in rows):.2e} mm, "
        f"max orientation {max(r['max_deg'] for r in rows):.2e} deg"
    )
    print(
        f"expert success: env {sum(r['env'] for r in rows)}/{len(rows)}, Python OSC replay "
        f"{sum(r['a'] for r in rows)}/{len(rows)}, plugin replay "
        f"{sum(r['b'] for r in rows)}/{len(rows)}; success differs in "
        f"{sum(r['a'] != r['b'] for r in rows)} case(s); the replay of the env's own actuation "
        f"({env_actuation}) == env trajectory in "
        f"{sum(r['same'] for r in rows)}/{len(rows)}"
    )

    print("\nstep response from home (9.8 cm, 30 deg), time to 90 %, and hold sag over 2 s:")
    sa, sb = step_response("motor"), step_response("osc_plugin")
    c = compare(sa["traj"], sb["traj"])
    print(
        f"{'controller':<14}{'t90 pos ms':>11}{'t90 ori ms':>11}{'err@2s mm':>10}"
        f"{'err@2s deg':>11}{'sag mm':>8}"
    )
    for name, s, mode in (("python OSC", sa, "motor"), ("plugin OSC", sb, "osc_plugin")):
        print(
            f"{name:<14}{s['t90_pos'] * 1e3:>11.1f}{s['t90_ori'] * 1e3:>11.1f}"
            f"{s['final_mm']:>10.3f}{s['final_deg']:>11.3f}{hold_sag(mode):>8.4f}"
        )
    dp = abs(sb["t90_pos"] / sa["t90_pos"] - 1)
    do = abs(sb["t90_ori"] / sa["t90_ori"] - 1)
    print(
        f"rise-time difference: position {dp * 100:.2f} %, orientation {do * 100:.2f} % "
        f"(goal <= {GOAL_RISE * 100:.0f} %); step trajectories differ by max "
        f"{c['max_mm']:.2e} mm / {c['max_deg']:.2e} deg"
    )

    if timer is not None and timer.n:
        tp, tf, ty = (timer.total[k] / timer.n * 1e6 for k in ("plugin", "floor", "python"))
        print(
            f"\nspeed of one control step ({FRAME_SKIP} physics steps), mean over {timer.n} "
            "expert control steps, all from the same states:"
        )
        print(f"  plugin mj_step(m, d, {FRAME_SKIP}) : {tp:8.1f} us   {tp / tf:5.3f}x floor")
        print(f"  physics floor ({FRAME_SKIP} x raw mj_step, motor model): {tf:8.1f} us   1.000x")
        print(
            f"  Python OSC loop (today)         : {ty:8.1f} us   {ty / tf:5.3f}x floor, "
            f"{ty / tp:5.2f}x the plugin"
        )


if __name__ == "__main__":
    main()
