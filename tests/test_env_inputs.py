"""The env's inputs as a careless or hostile user gives them: every bad one is refused with a
clear ValueError / TypeError before anything changes, and the episode then goes on exactly as
in a twin env that never saw the bad call (same observation arrays, same reward)."""

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import seqgrasp_env  # noqa: F401
from seqgrasp_env.bank import InitStateBank
from seqgrasp_env.npzio import atomic_savez
from seqgrasp_env.robustness import RobustnessConfig

OPTS = {"opposition": "f1", "object": "box_m"}
N_POINTS = 32


@pytest.fixture(scope="module")
def pair():
    """An env and its twin: both see the same good calls, only the env sees the bad ones."""
    envs = tuple(gym.make("SeqGrasp-v0", n_points=N_POINTS) for _ in range(2))
    yield envs
    for e in envs:
        e.close()


def _start(envs, seed=0, options=OPTS) -> np.ndarray:
    """Reset both envs alike and take one step; returns the start action."""
    for e in envs:
        e.reset(seed=seed, options=options)
    action = envs[0].unwrapped.task.ep.start_action.astype(np.float32)
    for e in envs:
        e.step(action)
    return action


def _assert_goes_on(env, twin, action) -> None:
    """The next step of ``env`` equals the twin's, bit for bit."""
    obs, reward, *_ = env.step(action)
    ref, ref_reward, *_ = twin.step(action)
    assert obs.keys() == ref.keys()
    for k in obs:
        np.testing.assert_array_equal(obs[k], ref[k], err_msg=k)
    assert reward == ref_reward


def _bank_state(stage=2) -> dict:
    return InitStateBank.load().for_stage(stage)[0].to_dict()


# ---------------------------------------------------------------- reset options


@pytest.mark.parametrize("stage", [2.0, np.array([2]), np.float64(1.0), "2", None], ids=repr)
def test_reset_stage_of_a_wrong_type_is_refused_before_the_episode_ends(pair, stage):
    """Item 5: the TypeError used to come after the old episode was gone."""
    env, twin = pair
    action = _start(pair)
    with pytest.raises(TypeError, match="stage must be one of"):
        env.reset(options={"stage": stage})
    _assert_goes_on(env, twin, action)


@pytest.mark.parametrize("stage", [2.0, np.array([2])], ids=repr)
def test_constructor_refuses_a_stage_that_is_not_an_int(stage):
    """Item 5: ``stage=2.0`` was accepted and every reset failed later."""
    with pytest.raises(TypeError, match="stage must be one of"):
        gym.make("SeqGrasp-v0", stage=stage, n_points=N_POINTS)


def test_a_bool_is_not_a_stage(pair):
    """Item 23: ``stage=True`` ran stage 1 (True == 1)."""
    env, twin = pair
    action = _start(pair)
    with pytest.raises(TypeError, match="got bool True"):
        env.reset(options={"stage": True})
    _assert_goes_on(env, twin, action)
    with pytest.raises(TypeError, match="got bool True"):
        gym.make("SeqGrasp-v0", stage=True, n_points=N_POINTS)


def test_history_string_is_one_os_name_not_its_characters(pair):
    """Item 33: ``history="f1"`` was split into 'f' and '1'."""
    env, twin = pair
    _, info = env.reset(seed=0, options={"stage": 2, "history": "f1", "opposition": "f2"})
    assert info["history"] == ["f1"] and info["stage"] == 2
    action = _start(pair)
    with pytest.raises(ValueError, match="unknown opposition space 'f1f2'"):
        env.reset(options={"stage": 3, "history": "f1f2"})
    _assert_goes_on(env, twin, action)


@pytest.mark.parametrize("options", [[("stage", 1)], "stage", 5, ("object", "box_m")], ids=repr)
def test_options_that_are_not_a_mapping_are_refused(pair, options):
    """Item 34: a list of pairs was taken by ``dict()``, a string failed inside it."""
    env, twin = pair
    action = _start(pair)
    with pytest.raises(TypeError, match="reset options must be a dict"):
        env.reset(options=options)
    _assert_goes_on(env, twin, action)


# ---------------------------------------------------------------- start states


def _with(state: dict, key: str, index, value) -> dict:
    state = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in state.items()}
    state[key][index] = value
    return state


@pytest.mark.parametrize(
    "key, index, value, match",
    [
        ("robot_qpos", 0, 1e9, "robot_qpos entries \\[0\\] are out of range"),
        ("robot_qpos", 7, 1.5, "robot_qpos entries \\[7\\]"),  # a hand joint (range +-0.47)
        ("object_qpos", (0, slice(0, 3)), 10.0, "object_qpos row 0 position"),
        ("object_qpos", (0, slice(3, 7)), 0.0, "norms \\[0.0\\], not 1"),
        ("object_qpos", (0, slice(3, 7)), 0.9, "not 1"),
    ],
    ids=["qpos-1e9", "hand-joint", "object-far", "zero-quat", "non-unit-quat"],
)
def test_init_state_outside_the_model_is_refused(pair, key, index, value, match):
    """Item 7: such states were accepted; the observation left its space and every step was
    ``sim_unstable``."""
    env, twin = pair
    action = _start(pair)
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options={"init_state": _with(_bank_state(), key, index, value)})
    _assert_goes_on(env, twin, action)


def test_init_state_within_the_joint_tolerance_is_accepted(pair):
    """The tolerance admits a joint a contact pushed just past its limit (the banks do)."""
    env, _ = pair
    state = _bank_state()
    high = env.unwrapped.task.robot_joint_range[7, 1]
    obs, _ = env.reset(seed=0, options={"init_state": _with(state, "robot_qpos", 7, high + 0.01)})
    assert env.observation_space.contains(obs)


def test_table_state_outside_the_workspace_is_refused(pair):
    env, twin = pair
    action = _start(pair)
    qpos = np.array([[10.0, 10.0, 10.0, 1, 0, 0, 0]])
    table = {"object_qpos": qpos, "object_qvel": np.zeros((1, 6))}
    with pytest.raises(ValueError, match="position"):
        env.reset(options={"object": "box_m", "table_state": table})
    _assert_goes_on(env, twin, action)


# ---------------------------------------------------------------- actions


@pytest.mark.parametrize("action", [["0.5"] * 22, np.full(22, "0.5")], ids=["list", "array"])
def test_string_actions_are_refused(pair, action):
    """Item 21: strings were converted to numbers and applied."""
    env, twin = pair
    good = _start(pair)
    with pytest.raises(TypeError, match="action must hold real numbers"):
        env.step(action)
    _assert_goes_on(env, twin, good)


def test_complex_actions_are_refused(pair):
    """Item 22: the imaginary part was dropped with a warning."""
    env, twin = pair
    good = _start(pair)
    with pytest.raises(TypeError, match="complex"):
        env.step(good.astype(np.complex128) + 1j)
    _assert_goes_on(env, twin, good)


# ---------------------------------------------------------------- robust env


def test_refused_reset_keeps_the_robust_episode_perturbed():
    """Item 6: a refused reset mid-episode undid the mass and friction perturbation and the
    episode went on unperturbed."""
    envs = [gym.make("SeqGrasp-Robust-v0", n_points=N_POINTS) for _ in range(2)]
    action = _start(envs, seed=3)
    model = envs[0].unwrapped.model
    mass, friction = model.body_mass.copy(), model.geom_friction.copy()
    with pytest.raises(ValueError, match="stage"):
        envs[0].reset(options={"stage": 4})
    np.testing.assert_array_equal(model.body_mass, mass)
    np.testing.assert_array_equal(model.geom_friction, friction)
    for _ in range(3):
        _assert_goes_on(*envs, action)


@pytest.mark.parametrize("field", ["depth_noise_std", "extrinsic_trans", "extrinsic_rot_deg"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_robust_config_refuses_non_finite_sizes(field, value):
    """Item 25: NaN / inf passed (all-NaN clouds, NaN extrinsics)."""
    with pytest.raises(ValueError, match=f"RobustnessConfig.{field} must be finite"):
        RobustnessConfig(**{field: value})


def test_robust_latency_is_a_whole_number_of_steps():
    """Item 26: ``latency=1.5`` gave a TypeError deep in list arithmetic at the reset."""
    with pytest.raises(TypeError, match=r"latency \(control steps\) must be an int >= 0"):
        RobustnessConfig(latency=1.5)
    with pytest.raises(ValueError, match="latency"):
        RobustnessConfig(latency=-1)
    assert RobustnessConfig(latency=np.int64(2)).latency == 2


# ---------------------------------------------------------------- files


def test_bank_rows_with_an_impossible_stage_name_the_file(tmp_path):
    """Item 24: a row with stage 7 gave "unknown opposition space ''" without the file."""
    from seqgrasp_env.bank import default_bank_path

    with np.load(default_bank_path()) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["stage"] = arrays["stage"].copy()
    arrays["stage"][3] = 7
    path = tmp_path / "bad_bank.npz"
    atomic_savez(path, **arrays)
    with pytest.raises(ValueError, match=r"bad_bank\.npz: rows \[3\] start stage \[7\]"):
        InitStateBank.load(path)
    arrays["stage"][3] = 2
    arrays["history"] = arrays["history"].copy()
    arrays["history"][3, 0] = "f9"
    atomic_savez(path, **arrays)
    with pytest.raises(ValueError, match=r"bad_bank\.npz, row 3: unknown opposition space"):
        InitStateBank.load(path)


def _mesh_files(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=[0.05, 0.045, 0.06])
    good = tmp_path / "good.stl"
    box.export(good)
    flat_vertices = box.vertices.copy()
    flat_vertices[:, 2] = 0.0
    flat = tmp_path / "flat.obj"
    trimesh.Trimesh(flat_vertices, box.faces, process=False).export(flat)
    point = tmp_path / "point.obj"
    point.write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    return {"good": good, "flat": flat, "point": point}


@pytest.mark.parametrize(
    "file, kwargs, match",
    [
        ("good", {"mass": math.nan}, "mass"),
        ("good", {"mass": math.inf}, "mass"),
        ("good", {"mass": -0.1}, "mass"),
        ("good", {"scale": math.nan}, "scale"),
        ("flat", {}, "spans 2 dimension"),
        ("point", {}, "spans 0 dimension"),
    ],
    ids=["mass-nan", "mass-inf", "mass-negative", "scale-nan", "flat", "one-point"],
)
def test_mesh_object_refuses_bad_numbers_and_degenerate_meshes_naming_the_file(
    tmp_path, file, kwargs, match
):
    """Item 8: NaN/inf mass was accepted (episodes ended at step 1); a flat or one-point mesh
    raised LinAlgError / QhullError, ``scale=nan`` a scipy error."""
    from seqgrasp_env.unseen import mesh_object

    path = _mesh_files(tmp_path)[file]
    with pytest.raises(ValueError, match=match) as err:
        mesh_object(path, **kwargs)
    assert str(path) in str(err.value)
    assert mesh_object(_mesh_files(tmp_path)["good"], mass=0.1).mass == 0.1


# ---------------------------------------------------------------- rendering, vector env


@pytest.mark.parametrize(
    "size, match",
    [
        ({"width": 0}, "render width must be an int >= 1, got 0"),
        ({"width": -5}, "render width must be an int >= 1, got -5"),
        ({"height": 0}, "render height must be an int >= 1"),
        ({"width": 100000}, r"exceeds the model's offscreen buffer 640x480.*SceneConfig\("),
        ({"height": 5000}, "render_height=5000"),
    ],
    ids=["zero", "negative", "zero-height", "huge", "huge-height"],
)
def test_render_size_is_checked_before_mujoco(size, match):
    """Items 27-29: width 0 gave an empty image, a negative one failed deep in MuJoCo, a huge
    one blamed MUJOCO_GL."""
    with pytest.raises(ValueError, match=match):
        gym.make("SeqGrasp-v0", n_points=N_POINTS, render_mode="rgb_array", **size)


def test_offscreen_renderer_checks_the_size_too():
    """The renderer other tools build (the sequence video) gets the same checks."""
    from seqgrasp_env.env import _offscreen_renderer

    model = gym.make("SeqGrasp-v0", n_points=N_POINTS).unwrapped.model
    with pytest.raises(ValueError, match="render width"):
        _offscreen_renderer(model, 48, 0)
    with pytest.raises(ValueError, match="offscreen buffer"):
        _offscreen_renderer(model, 48, 100000)


def test_closed_vector_env_says_it_is_closed():
    """Item 31: ``step`` after ``close`` said "cannot schedule new futures after shutdown"."""
    env = gym.make_vec(
        "SeqGrasp-v0", num_envs=2, vectorization_mode="vector_entry_point", n_points=N_POINTS
    )
    env.reset(seed=0)
    with pytest.raises(TypeError, match="actions must hold real numbers"):
        env.step(np.full((2, 22), "0.5"))
    with pytest.raises(TypeError, match="reset options must be a dict"):
        env.reset(options=[("stage", 1)])
    env.close()
    with pytest.raises(RuntimeError, match="env is closed"):
        env.step(np.zeros((2, 22), np.float32))
    with pytest.raises(RuntimeError, match="env is closed"):
        env.reset(seed=0)


# ---------------------------------------------------------------- property-based

_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["f1", "f2", "f3", "f4", "box_m", "sphere_s", "", "f", "2", "teapot"]),
)
_ARRAYS = st.one_of(
    st.builds(lambda n, x: np.full(n, x), st.integers(0, 5), st.integers(-2, 4)),
    st.builds(lambda n: np.array(["f1"] * n), st.integers(0, 3)),
    st.just(np.array([1, 1, 0, 0])),
    st.just(np.array([[0, 1, 1, 0]])),
    st.just(np.array([0.0, 0.0, 1.0, 1.0]) + 0j),
    st.just(np.array([np.nan] * 4)),
)
_VALUES = st.recursive(
    st.one_of(_SCALARS, _ARRAYS),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.sampled_from(["a", "stage"]), inner)
    ),
    max_leaves=4,
)
_KEYS = st.sampled_from(
    ["stage", "opposition", "object", "history", "waiting", "init_state", "table_state", "x"]
)


def _near(valid: list, odd: list):
    """Valid values of an option, values a careless user passes for it, and any junk."""
    return st.one_of(st.sampled_from(valid), st.sampled_from(odd), st.sampled_from(odd), _VALUES)


_OPTION_VALUES = {
    "stage": _near([1, 2, 3], [0, 4, 2.0, True, np.int64(2), np.array([2]), "2"]),
    "opposition": _near(["f1", "f2", "f3", "f4"], [[1, 1, 0, 0], np.array([0.0, 0, 1, 1]), "F1"]),
    "object": _near(["box_m", "sphere_s", "cylinder_l"], ["unseen/cone_m", b"box_m", "box"]),
    "history": _near([["f1"], "f2", ["f2", "f1"]], [["f1", "f1"], [np.array([1, 1, 0, 0])]]),
    "waiting": _near(["box_m", ["sphere_s"]], [["box_m", "box_m", "box_m"], ["teapot"]]),
    "init_state": _near([_bank_state()], [{"version": 1}, _bank_state(3)]),
    "table_state": _near([{"object_qpos": np.zeros((1, 7))}], [{"object_qvel": [0] * 6}]),
}
_NAMED_OPTIONS = st.fixed_dictionaries({}, optional=_OPTION_VALUES)
_OPTIONS = st.one_of(
    _NAMED_OPTIONS,  # three times: most draws name real options
    _NAMED_OPTIONS,
    _NAMED_OPTIONS,
    st.dictionaries(_KEYS, _VALUES, min_size=1, max_size=2),
    _VALUES,
    st.lists(st.tuples(_KEYS, _VALUES), max_size=2),
)


def _check_refused_or_in_space(pair, call) -> None:
    """``call(env)`` either raises ValueError / TypeError and the env goes on exactly as its
    twin, or gives an observation inside the observation space."""
    env, twin = pair
    action = _start(pair)
    try:
        obs = call(env)
    except (ValueError, TypeError):
        event("refused")
        _assert_goes_on(env, twin, action)
        return
    event("accepted")
    assert env.observation_space.contains(obs)


@settings(
    max_examples=150,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(options=_OPTIONS)
def test_any_reset_options_are_refused_cleanly_or_give_an_observation_in_space(pair, options):
    _check_refused_or_in_space(pair, lambda env: env.reset(options=options)[0])


def _filled(shape, dtype, fill) -> np.ndarray:
    with np.errstate(all="ignore"):  # inf or NaN cast to an int dtype: any value will do
        return np.full(shape, fill).astype(dtype)


_ACTIONS = st.one_of(
    _VALUES,
    st.builds(
        _filled,
        st.sampled_from([(22,), (21,), (1, 22), (22, 1), (), (0,)]),
        st.sampled_from(["float32", "float64", "int64", "bool", "complex128", "<U3", "object"]),
        st.one_of(st.integers(-3, 3), st.floats(allow_nan=True, allow_infinity=True)),
    ),
    st.lists(st.one_of(_SCALARS, st.floats(-1, 1)), min_size=22, max_size=22),
    # In shape and finite: accepted, clipped where out of range.
    st.builds(np.array, st.lists(st.floats(-10, 10), min_size=22, max_size=22)),
    st.builds(np.array, st.lists(st.integers(-2, 2), min_size=22, max_size=22)),
)


@settings(
    max_examples=150,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(action=_ACTIONS)
def test_any_action_is_refused_cleanly_or_gives_an_observation_in_space(pair, action):
    _check_refused_or_in_space(pair, lambda env: env.step(action)[0])
