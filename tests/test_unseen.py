"""Held-out objects: each compiles, rests stably on the table and yields partial and full-surface
clouds; the default model is untouched; user meshes load by path; bad or oversized meshes and
objects missing from the model give clear errors."""

import gymnasium as gym
import numpy as np
import pytest

import seqgrasp_env  # noqa: F401
from seqgrasp_env.objects import OBJECT_NAMES, get_object
from seqgrasp_env.unseen import UNSEEN_NAMES, mesh_object


@pytest.fixture(scope="module")
def env():
    e = gym.make("SeqGrasp-v0", extra_objects=UNSEEN_NAMES, object_set=UNSEEN_NAMES)
    yield e
    e.close()


@pytest.mark.parametrize("name", UNSEEN_NAMES)
def test_unseen_object_rests_and_is_seen(env, name):
    spec = get_object(name)
    assert spec.kind == "mesh" and 0.0125 <= spec.half_width <= 0.035
    obs, _ = env.reset(seed=1, options={"object": name, "opposition": "f1"})
    u = env.unwrapped
    slot = u.task.ep.target_slot
    start_pos = u.physics.slot_pos(slot)
    hold = u.task.ep.start_action.astype(np.float32)
    for _ in range(40):  # 2 s with the hand at home
        obs, _, _, _, info = env.step(hold)
    assert not info["sim_unstable"]
    assert np.linalg.norm(u.physics.slot_pos(slot) - start_pos) < 0.003  # it stays put
    seen = np.any(obs["point_cloud"] != 0, axis=1)
    assert seen.all()  # the camera sees it: every point is an object hit
    full = u.full_object_clouds()["target"]
    # full-surface samples lie on the (convex) mesh: on its boundary, the largest signed
    # distance to the face planes is 0
    from seqgrasp_env.full_cloud import object_mesh

    mesh = object_mesh(spec)
    local = (full - u.physics.slot_pos(slot)) @ _rot(u, slot)
    normals = mesh.face_normals
    offsets = np.einsum("ij,ij->i", normals, mesh.triangles[:, 0])
    plane_dist = (local @ normals.T - offsets).max(axis=1)
    assert full.shape == (1024, 3) and np.abs(plane_dist).max() < 1e-3


def _rot(u, slot):
    import mujoco

    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, u.physics.slot_quat(slot))
    return mat.reshape(3, 3)


def test_default_model_has_no_extra_objects():
    e = gym.make("SeqGrasp-v0")
    u = e.unwrapped
    assert u.physics.object_names == OBJECT_NAMES and u.model.nmesh == 0
    assert u.object_set == OBJECT_NAMES
    with pytest.raises(ValueError, match="extra_objects"):
        e.reset(options={"object": "unseen/cone_m"})
    e.close()


def test_draws_from_the_object_set(env):
    drawn = {env.reset(seed=s)[1]["object"] for s in range(12)}
    assert drawn <= set(UNSEEN_NAMES) and len(drawn) > 1


def test_user_meshes_load_by_path_and_bad_ones_are_refused(tmp_path):
    import trimesh

    good = tmp_path / "block.stl"
    trimesh.creation.box(extents=[0.05, 0.045, 0.06]).export(good)
    e = gym.make("SeqGrasp-v0", extra_objects=[str(good)])
    obs, info = e.reset(seed=0, options={"object": str(good), "opposition": "f2"})
    assert info["object"] == str(good)
    e.close()
    big = tmp_path / "big.stl"
    trimesh.creation.box(extents=[0.2, 0.2, 0.05]).export(big)
    with pytest.raises(ValueError, match="half-width of 10.0 cm"):
        mesh_object(big)
    assert mesh_object(big, scale=0.25).half_width == pytest.approx(0.025)
    tall = tmp_path / "tall.stl"
    trimesh.creation.box(extents=[0.05, 0.05, 0.3]).export(tall)
    with pytest.raises(ValueError, match="30.0 cm tall"):
        mesh_object(tall)
    with pytest.raises(ValueError, match="does not exist"):
        mesh_object(tmp_path / "none.stl")
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"not a mesh at all")
    with pytest.raises(ValueError, match="junk.stl"):
        mesh_object(junk)
    with pytest.raises(ValueError, match="unknown unseen object"):
        get_object("unseen/teapot")


def test_an_asymmetric_mesh_is_put_in_its_principal_axes():
    """The slot body's inertia is diagonal in its own axes: a mesh whose products of inertia
    are not zero is re-expressed in its principal axes; a symmetric one is left as it is."""
    import trimesh

    from seqgrasp_env.unseen import spec_from_mesh

    skew = trimesh.creation.box(extents=[0.05, 0.03, 0.04])
    skew.apply_transform(trimesh.transformations.rotation_matrix(0.5, [0, 0, 1]))
    spec = spec_from_mesh("skew", skew, 0.08)
    verts = np.asarray(spec.mesh_vertices).reshape(-1, 3)
    inertia = trimesh.Trimesh(verts, np.asarray(spec.mesh_faces).reshape(-1, 3)).moment_inertia
    off = inertia - np.diag(np.diag(inertia))
    assert np.abs(off).max() < 1e-9 * np.abs(inertia).max() + 1e-15
    cone = get_object("unseen/cone_m")
    assert np.asarray(cone.mesh_vertices).reshape(-1, 3)[:, 2].max() == pytest.approx(
        0.0525
    )  # still upright
