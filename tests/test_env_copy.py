"""Copies of the env and of its mjData are independent and step exactly as the original: pickle
(same process and a fresh one), copy.copy, copy.deepcopy, and mujoco.MjData's copy, deepcopy,
pickle and mj_copyData, with the seqgrasp.osc plugin and with the Python OSC ("motor").

Each case runs in its own interpreter, so a crash in MuJoCo (a double free aborts with exit
134, a dangling pointer segfaults) fails that test instead of killing pytest.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from seqgrasp_env.physics import _unpickle_physics

ROOT = Path(__file__).resolve().parents[1]

# Shared by every case: build an env, step it, compare two rollouts bit for bit.
PRELUDE = """
import copy, gc, pickle, sys
import numpy as np
import gymnasium as gym
import mujoco
import seqgrasp_env
from seqgrasp_env.models.scene import SceneConfig
from seqgrasp_env.spaces import action_space

ACT = sys.argv[1]
N = 50

def make():
    e = gym.make("SeqGrasp-v0", scene_config=SceneConfig(arm_actuation=ACT))
    e.reset(seed=0)
    return e

def actions(n=N, seed=1):
    space = action_space()
    rng = np.random.default_rng(seed)
    return [rng.uniform(space.low, space.high).astype(np.float32) for _ in range(n)]

def same(a, b, where):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            same(a[k], b[k], f"{where}/{k}")
    else:
        x, y = np.asarray(a), np.asarray(b)
        assert x.dtype == y.dtype and x.shape == y.shape, where
        assert x.tobytes() == y.tobytes(), f"{where} differs"

def rollout(env, acts):
    out = []
    for a in acts:
        obs, rew, term, trunc, info = env.step(a)
        info = {k: v for k, v in info.items() if not k.startswith("episode")}
        out.append((obs, rew, term, trunc, info, env.unwrapped.physics.data.qpos.copy()))
    return out

def same_rollouts(r1, r2):
    assert len(r1) == len(r2)
    for t, (x, y) in enumerate(zip(r1, r2)):
        for name, u, v in zip(("obs", "reward", "term", "trunc", "info", "qpos"), x, y):
            same(u, v, f"step {t} {name}")

WARM = actions(5, seed=7)
"""


def run_case(body: str, arm_actuation: str, *args: str, timeout: float = 60) -> str:
    """Runs PRELUDE + body in a fresh interpreter; asserts exit 0 and 'OK' last in stdout."""
    code = PRELUDE + textwrap.dedent(body)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    res = subprocess.run(
        [sys.executable, "-c", code, arm_actuation, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT,
    )
    assert res.returncode == 0, (
        f"exit {res.returncode}\nstdout:\n{res.stdout[-2000:]}\nstderr:\n{res.stderr[-4000:]}"
    )
    assert res.stdout.strip().endswith("OK"), res.stdout[-2000:]
    return res.stdout


ACTUATIONS = ["osc_plugin", "motor"]

ENV_COPIES = """
e = make()
rollout(e, WARM)  # mid-episode: warm-started solver, a target in ctrl, a clipped-action count
copies = {
    "pickle": pickle.loads(pickle.dumps(e)),
    "deepcopy": copy.deepcopy(e),
    "copy_unwrapped": copy.copy(e.unwrapped),
}
assert copies["copy_unwrapped"].physics.data is not e.unwrapped.physics.data
acts = actions()
ref = rollout(e, acts)
for name, c in copies.items():
    same_rollouts(ref, rollout(c, acts))
    # a later episode too: the generator and the bank came along
    o1, _ = e.reset(seed=3)
    o2, _ = c.reset(seed=3)
    same(o1, o2, name + " reset")
    same_rollouts(rollout(e, acts[:10]), rollout(c, acts[:10]))
# the original goes first: a copy that borrowed its plugin data would now read freed memory
del e
gc.collect()
for c in copies.values():
    rollout(c, acts[:3])
del copies
gc.collect()
print("OK")
"""


@pytest.mark.parametrize("arm_actuation", ACTUATIONS)
def test_env_pickle_deepcopy_and_copy_step_as_the_original(arm_actuation):
    run_case(ENV_COPIES, arm_actuation)


SHALLOW_WRAPPER_COPY = """
e = make()
rollout(e, WARM)
ref = copy.deepcopy(e)
c = copy.copy(e)  # Gymnasium's wrappers copy shallowly: c drives e's simulation
acts = actions()
same_rollouts(rollout(ref, acts), rollout(c, acts))
del c
gc.collect()
rollout(e, acts[:3])
print("OK")
"""


@pytest.mark.parametrize("arm_actuation", ACTUATIONS)
def test_copy_of_the_wrapped_env_is_safe(arm_actuation):
    run_case(SHALLOW_WRAPPER_COPY, arm_actuation)


PICKLE_WRITE = """
e = make()
rollout(e, WARM)
blob = pickle.dumps(e)
acts = actions()
ref = rollout(e, acts)
with open(sys.argv[2], "wb") as f:
    pickle.dump({"env": blob, "acts": acts, "ref": ref}, f)
print("OK")
"""

PICKLE_READ = """
with open(sys.argv[2], "rb") as f:
    saved = pickle.load(f)
e = pickle.loads(saved["env"])
same_rollouts(saved["ref"], rollout(e, saved["acts"]))
e.reset(seed=4)
rollout(e, saved["acts"][:5])
del e
gc.collect()
print("OK")
"""


@pytest.mark.parametrize("arm_actuation", ACTUATIONS)
def test_env_pickled_in_one_process_steps_the_same_in_a_fresh_one(arm_actuation, tmp_path):
    blob = tmp_path / "env.pkl"
    run_case(PICKLE_WRITE, arm_actuation, str(blob))
    # the reader never built a model: unpickling alone has to register the plugin
    run_case(PICKLE_READ, arm_actuation, str(blob))


DATA_COPIES = """
e = make()
rollout(e, WARM)
p = e.unwrapped.physics
m, d = p.model, p.data
def into_fresh(src):
    dst = mujoco.MjData(m)
    mujoco.mj_step(m, dst)  # a used destination: its own state must all be overwritten
    mujoco.mj_copyData(dst, m, src)
    return dst
copies = {
    "copy": copy.copy(d),
    "deepcopy": copy.deepcopy(d),
    "pickle": pickle.loads(pickle.dumps(d)),
    "mj_copyData": into_fresh(d),
}
ref = []
for _ in range(N):
    mujoco.mj_step(m, d)
    ref.append((d.qpos.copy(), d.qvel.copy(), d.actuator_force.copy()))
del e, p, d
gc.collect()  # the original mjData is freed before any copy steps
for name, c in copies.items():
    for t in range(N):
        mujoco.mj_step(m, c)
        for u, v in zip(ref[t], (c.qpos, c.qvel, c.actuator_force)):
            assert u.tobytes() == v.tobytes(), f"{name}: step {t} differs"
    if ACT == "osc_plugin":  # the OSC did act: the arm's forces are not zero
        assert np.abs(c.actuator_force[:7]).max() > 0, name
# a copy of a copy, deleted in another order
c2 = copy.copy(copies["pickle"])
del copies
gc.collect()
mujoco.mj_step(m, c2)
del c2
gc.collect()
print("OK")
"""


@pytest.mark.parametrize("arm_actuation", ACTUATIONS)
def test_mjdata_copies_step_as_the_original(arm_actuation):
    run_case(DATA_COPIES, arm_actuation)


MANY_DATAS = """
from seqgrasp_env.controller import OSCConfig
from seqgrasp_env.physics import Physics
# two models whose OSC configurations differ: a copy that found the other's would diverge
pa = Physics(SceneConfig(osc=OSCConfig()))
pb = Physics(SceneConfig(osc=OSCConfig(kp_pos=60.0, kp_null=3.0)))
for p in (pa, pb):
    p.go_home()
    p.data.ctrl[p.arm_act[:3]] = [0.45, 0.05, 0.35]
    mujoco.mj_forward(p.model, p.data)
def trajectory(m, d, n=20):
    out = []
    for _ in range(n):
        mujoco.mj_step(m, d)
        out.append(d.qpos.tobytes())
    return out
want = {id(p): trajectory(p.model, copy.copy(p.data)) for p in (pa, pb)}
assert want[id(pa)] != want[id(pb)]
rng = np.random.default_rng(0)
live = []
for k in range(150):  # grows the ownership table several times, removes at random
    p = (pa, pb)[k % 2]
    live.append((p, copy.copy(p.data) if k % 3 else pickle.loads(pickle.dumps(p.data))))
    if rng.random() < 0.4:
        live.pop(int(rng.integers(len(live))))
gc.collect()
for p, d in live:
    assert trajectory(p.model, d) == want[id(p)]
print(len(live), "OK")
"""


def test_many_copies_of_two_models_each_keep_their_own_configuration():
    run_case(MANY_DATAS, "osc_plugin", timeout=90)


RENDERER = """
e = make()
class Unpicklable:  # stands in for an open renderer (an OpenGL context does not copy)
    def __reduce__(self):
        raise TypeError("cannot pickle a renderer")
r = e.unwrapped._scene_renderer
r._renderer = r._viewer = Unpicklable()
for c in (pickle.loads(pickle.dumps(e)), copy.deepcopy(e), copy.copy(e.unwrapped)):
    rc = c.unwrapped._scene_renderer
    assert rc._renderer is None and rc._viewer is None
assert isinstance(r._renderer, Unpicklable)  # the original keeps its own
r._renderer = r._viewer = None
print("OK")
"""


def test_copies_leave_the_renderer_behind():
    run_case(RENDERER, "osc_plugin")


def test_a_pickle_naming_another_plugin_slot_is_refused():
    """A model names its plugins by slot; where seqgrasp.osc registered at another one (other
    plugin libraries loaded first) the wrong plugin would run: refused before the model loads."""
    from seqgrasp_env.native import osc_plugin_slot

    here = osc_plugin_slot()
    assert _unpickle_physics((here,)).__class__.__name__ == "Physics"
    with pytest.raises(RuntimeError, match=f"slot.*{here + 1}.*registered at slot {here}"):
        _unpickle_physics((here + 1,))
