"""Privileged full object clouds: points on each primitive's true surface, in the world at the
object's pose, deterministic, and never in the observation (info only when asked for)."""

import gymnasium as gym
import numpy as np
import pytest

import seqgrasp_env  # noqa: F401
from seqgrasp_env.full_cloud import surface_samples
from seqgrasp_env.objects import get_object


@pytest.mark.parametrize("name", ["sphere_m", "cylinder_ml", "box_ml"])
def test_samples_lie_on_the_true_surface_and_cover_it(name):
    spec = get_object(name)
    pts = surface_samples(name, 2000, seed=1)
    assert pts.shape == (2000, 3)
    np.testing.assert_array_equal(pts, surface_samples(name, 2000, seed=1))
    if spec.kind == "sphere":
        np.testing.assert_allclose(np.linalg.norm(pts, axis=1), spec.size[0], atol=1e-9)
    elif spec.kind == "cylinder":
        r, h = spec.size
        on_side = np.isclose(np.linalg.norm(pts[:, :2], axis=1), r, atol=1e-9)
        on_caps = np.isclose(np.abs(pts[:, 2]), h, atol=1e-9)
        assert np.all(on_side | on_caps) and on_side.mean() > 0.5
    else:
        half = np.asarray(spec.size)
        assert np.all(np.abs(pts) <= half + 1e-9)
        assert np.all(np.isclose(np.abs(pts), half, atol=1e-9).any(axis=1))
        for axis in range(3):  # every face pair is sampled
            assert np.isclose(np.abs(pts[:, axis]), half[axis], atol=1e-9).any()


def test_env_clouds_follow_the_objects_and_stay_out_of_the_observation():
    env = gym.make("SeqGrasp-v0", point_cloud=False, stage=2)
    obs, info = env.reset(seed=4)
    assert "full_cloud_target" not in info and "full_cloud_target" not in obs
    clouds = env.unwrapped.full_object_clouds(n_points=500)
    assert clouds["target"].shape == (500, 3) and clouds["held"].shape == (1, 500, 3)
    p = env.unwrapped.physics
    target = get_object(info["object"])
    centre = p.data.geom_xpos[p.active_slot_geom[1]]
    if target.kind == "sphere":
        np.testing.assert_allclose(
            np.linalg.norm(clouds["target"] - centre, axis=1), target.size[0], atol=1e-9
        )
    assert np.linalg.norm(clouds["target"].mean(0) - centre) < 0.01
    env.close()
    env = gym.make("SeqGrasp-v0", point_cloud=False, stage=1, privileged_info=True)
    _, info = env.reset(seed=4)
    assert info["full_cloud_target"].shape == (1024, 3) and info["full_cloud_held"].shape == (
        0,
        1024,
        3,
    )
    _, _, _, _, info = env.step(env.unwrapped.task.ep.start_action.astype(np.float32))
    assert "full_cloud_target" in info
    env.close()
