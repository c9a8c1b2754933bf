"""SeqDiffuser: grasp representation, extraction from expert files, planner (path found, goal in
collision reported), the planned pipeline lifting an object with the expert's grasp, training a
few steps, checkpoint round trip, acting through the shared evaluation."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import seqgrasp_env  # noqa: F401
from baselines.seqdiffuser.config import get_profile
from baselines.seqdiffuser.grasps import (
    GRASP_DIM,
    Grasp,
    GraspSet,
    decode_grasp,
    extract_grasps,
    grasp_from_actions,
    held_cloud,
    load_grasps,
    phase_indices,
    rot6d,
    rot6d_to_mat,
    save_grasps,
)
from baselines.seqdiffuser.planner import PlanningScene
from baselines.seqdiffuser.policy import SeqDiffuserPolicy
from baselines.seqdiffuser.train import main as train_main
from modex_policies.core.checkpoint import CheckpointError, load_policy, save_policy
from modex_policies.evaluation.protocol import TrialSpec
from modex_policies.evaluation.trial import run_trial
from seqgrasp_env.data import collect
from seqgrasp_env.expert import ExecutorConfig, plan_for_env
from seqgrasp_env.kinematics import axis_angle_to_quat


@pytest.fixture(scope="module")
def expert_files(tmp_path_factory):
    """Two real expert episodes at stage 1 (f1, f2 on sphere_m)."""
    root = tmp_path_factory.mktemp("demos")
    (root / "stage1").mkdir()
    for job in [
        j for j in collect.plan_jobs(1, 1, 0, root) if j[2] == "sphere_m" and j[3] in ("f1", "f2")
    ]:
        collect.run_job(job)
    return root


def _expert_grasp(env) -> tuple[Grasp, str]:
    plan, _ = plan_for_env(env)
    pre = plan.hand_pos - plan.approach * plan.approach_distance
    close = plan.hand_pos if plan.close_pos is None else plan.close_pos
    return Grasp(
        plan.hand_pos, plan.hand_quat, pre, close, plan.open_q, plan.close_q
    ), plan.opposition


def test_rot6d_and_grasp_round_trip():
    rng = np.random.default_rng(0)
    q = axis_angle_to_quat(rng.normal(size=3))
    mat = np.zeros(9)
    import mujoco

    mujoco.mju_quat2Mat(mat, q)
    assert np.allclose(rot6d_to_mat(rot6d(mat.reshape(3, 3))), mat.reshape(3, 3), atol=1e-9)
    pre = np.concatenate([[0.5, 0.1, 0.3], [0.1, 2.0, 0.3], rng.uniform(0, 1, 16)])
    at = pre.copy()
    at[2] = 0.2
    closed = at.copy()
    closed[0] += 0.01
    closed[6:] += 0.3
    c = np.array([0.5, 0.1, 0.05])
    g = grasp_from_actions(pre, at, closed, c)
    assert g.shape == (GRASP_DIM,)
    d = decode_grasp(g, c)
    assert np.allclose(d.hand_pos, at[:3]) and np.allclose(d.pre_pos, pre[:3])
    assert np.allclose(d.close_pos, closed[:3]) and np.allclose(d.close_q, closed[6:])
    assert np.allclose(d.action(d.hand_pos, d.open_q), at, atol=1e-6)  # same pose, same targets
    plan = d.plan("f1")
    assert np.isclose(plan.approach_distance, 0.1) and np.allclose(plan.approach, [0, 0, -1])
    with pytest.raises(ValueError, match="finite"):
        decode_grasp(np.full(GRASP_DIM, np.nan), c)


def test_held_cloud_packing():
    n = 4
    assert np.all(held_cloud(np.zeros((0, n, 3)), n) == 0) and held_cloud(
        np.zeros((0, n, 3)), n
    ).shape == (8, 3)
    one = np.arange(12, dtype=float).reshape(1, n, 3)
    packed = held_cloud(one, n)
    assert (
        packed.shape == (8, 3)
        and np.allclose(packed[:4], one[0])
        and np.allclose(packed[4:], one[0])
    )
    with pytest.raises(ValueError, match="at most 2"):
        held_cloud(np.zeros((3, n, 3)), n)


def test_extraction_reads_the_experts_grasp(expert_files, tmp_path):
    grasps = extract_grasps(expert_files, n_points=64)
    assert len(grasps["grasp"]) == 2 and grasps["target_cloud"].shape == (2, 64, 3)
    assert np.allclose(grasps["target_cloud"].mean(axis=1), 0.0, atol=1e-6)  # centred
    # The extracted grasp is the expert's plan: replanning the same reset gives the same pose.
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    from seqgrasp_env.data import episode_files as ef

    f = sorted(ef.stage_files(expert_files, 1))[0]
    data = ef.read_episode(f)
    env.reset(
        seed=int(data["seed"]),
        options={"stage": 1, "opposition": str(data["opposition"]), "object": str(data["object"])},
    )
    g, _ = _expert_grasp(env)
    centroid = env.unwrapped.full_object_clouds(n_points=64)["target"].mean(axis=0)
    row = [
        i
        for i in range(2)
        if grasps["opposition"][i].tolist() == data["obs_opposition"][0].tolist()
    ][0]
    d = decode_grasp(grasps["grasp"][row], centroid)
    assert np.allclose(d.hand_pos, g.hand_pos, atol=1e-5) and np.allclose(
        d.close_q, g.close_q, atol=1e-5
    )
    assert np.allclose(d.pre_pos, g.pre_pos, atol=1e-5) and np.allclose(
        d.open_q, g.open_q, atol=1e-5
    )
    assert np.allclose(d.close_pos, g.close_pos, atol=1e-5)
    assert abs(abs(np.dot(d.hand_quat, g.hand_quat)) - 1) < 1e-6
    assert phase_indices(ExecutorConfig()) == (24, 49, 69)
    save_grasps(tmp_path / "g.npz", grasps)
    assert np.array_equal(load_grasps(tmp_path / "g.npz")["grasp"], grasps["grasp"])
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="corrupt"):
        load_grasps(tmp_path / "bad.npz")
    batch = GraspSet(grasps, 16).batch(np.array([0, 1]))
    assert batch["target_cloud"].shape == (2, 16, 3) and batch["held_cloud"].shape == (2, 32, 3)
    env.close()


def test_planner_finds_a_path_and_reports_a_goal_in_collision():
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    env.reset(seed=1, options={"stage": 1, "opposition": "f2"})
    g, _ = _expert_grasp(env)
    scene = PlanningScene(env)
    q_pre = scene.ik(g.pre_pos, g.hand_quat)
    assert q_pre is not None
    pos, _ = scene.hand_pose(q_pre)
    assert np.linalg.norm(pos - g.pre_pos) < scene.config.ik_pos_tol
    path, why = scene.plan(scene.start_arm, q_pre, g.open_q)
    assert why == "" and path.shape == (scene.config.waypoints, 7)
    assert np.allclose(path[0], scene.start_arm) and np.allclose(path[-1], q_pre)
    assert not any(scene.in_collision(q, g.open_q) for q in path)
    # A hand pushed 2 cm into the table: the goal is refused with a reason, no exception.
    below = g.hand_pos.copy()
    below[2] = -0.02
    q_bad = scene.ik(below, g.hand_quat, q_pre)
    assert q_bad is not None and scene.in_collision(q_bad, g.open_q)
    path, why = scene.plan(scene.start_arm, q_bad, g.open_q)
    assert path is None and "goal configuration in collision" in why
    # The snapshot is private: the env's own state did not move.
    assert np.allclose(env.unwrapped.physics.data.qpos[scene.arm_qpos], scene.start_arm)
    env.close()


def test_rrt_connect_path_depends_only_on_its_query():
    """OMPL is re-seeded per query: the same query planned before and after other plans in one
    process (an evaluation worker's life) returns the very same path, and the path detours."""
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    env.reset(seed=1, options={"stage": 1, "opposition": "f2"})
    scene = PlanningScene(env)
    start = scene.start_arm.copy()
    wall = start[0] + 0.3

    def blocked(q, hand_q):  # a wall across joint 1, open only above joint 2 = start + 0.3
        return abs(q[0] - wall) < 0.05 and q[1] < start[1] + 0.3

    scene.in_collision = blocked
    hand = np.zeros(16)
    goal_b = start + np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    goal_a = start + np.array([0.6, 0.0, 0.2, 0.0, 0.0, 0.0, 0.1])
    path_b, why = scene._rrt_connect(start, goal_b, hand, 2.0)
    assert why == "" and path_b.max(axis=0)[1] > start[1] + 0.3  # went over the wall
    assert not any(blocked(q, hand) for q in path_b)
    for _ in range(2):
        assert scene._rrt_connect(start, goal_a, hand, 2.0)[0] is not None
    again, _ = scene._rrt_connect(start, goal_b, hand, 2.0)
    assert np.array_equal(again, path_b)
    env.close()


def test_held_objects_move_rigidly_with_the_hand():
    env = gym.make("SeqGrasp-v0", stage=2, point_cloud=False)
    env.reset(seed=3, options={"opposition": "f2", "history": ["f1"]})
    p = env.unwrapped.physics
    scene = PlanningScene(env)
    assert scene.held_slots == [0] and scene.held_geom.sum() == 1
    adr = p.slot_qpos[0]
    scene.set_configuration(scene.start_arm)
    assert np.allclose(scene.data.qpos[adr], p.data.qpos[adr], atol=1e-9)  # at rest: unchanged

    def relative(q):
        scene.set_configuration(q)
        pos, rot = (
            scene.data.site_xpos[scene.hand_site],
            scene.data.site_xmat[scene.hand_site].reshape(3, 3),
        )
        return rot.T @ (scene.data.xpos[p.slot_body[0]] - pos), rot.T @ scene.data.xmat[
            p.slot_body[0]
        ].reshape(3, 3)

    r0, m0 = relative(scene.start_arm)
    moved = scene.start_arm + np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.2, 0.4])
    r1, m1 = relative(moved)
    assert np.allclose(r0, r1, atol=1e-9) and np.allclose(m0, m1, atol=1e-9)
    assert not np.allclose(scene.data.xpos[p.slot_body[0]], p.data.xpos[p.slot_body[0]])
    # A straight segment through the table is not free; the planned path has exact waypoints.
    assert scene.resample(np.stack([scene.start_arm, moved])).shape == (scene.config.waypoints, 7)
    env.close()


def test_planned_pipeline_lifts_with_the_experts_grasp():
    """Rank -> RRTConnect -> FK transit -> scripted closure really lifts the object (the planner
    half of SeqDiffuser, fed the expert's grasp instead of a sampled one)."""
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    env.reset(seed=5, options={"stage": 1, "opposition": "f1", "object": "cylinder_m"})
    policy = SeqDiffuserPolicy(get_profile("cpu").policy)
    policy.bind(env)
    g, os_ = _expert_grasp(env)
    scene = PlanningScene(env, policy.planner_config)
    ranked, counts = policy.rank_candidates(scene, [g], os_)
    assert ranked and ranked[0][0] == 2, counts  # both f1 fingers touch at the closure posture
    # the unranked variant sends the first sample on with the same pre-grasp IK solution
    first, _ = policy.first_candidate(scene, [g, g])
    assert len(first) == 1 and first[0][1] == 0
    np.testing.assert_allclose(first[0][2], ranked[0][2])
    path, _ = scene.plan(scene.start_arm, ranked[0][2], g.open_q)
    acts = policy._actions_for(scene, g, os_, path)
    assert len(acts) <= 150
    for k in range(150):
        *_, info = env.step(acts[min(k, len(acts) - 1)].astype(np.float32))
    assert info["is_success"] and info["target_dz"] > 0.1
    env.close()


def test_train_checkpoint_and_act_through_the_evaluation(expert_files, tmp_path):
    out = tmp_path / "run"
    assert (
        train_main(
            [
                "--profile",
                "test",
                "--dataset",
                str(expert_files),
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    policy = load_policy(out / "policy.safetensors")
    assert isinstance(policy, SeqDiffuserPolicy)
    again = load_policy(out / "policy.safetensors")
    for a, b in zip(policy.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)
    env = gym.make("SeqGrasp-v0")
    row = run_trial(
        policy, env, TrialSpec(stage=1, opposition="f2", seed=0, trial=0, env_seed=123, history="")
    )
    assert row["valid"] and row["steps"] == 150
    # Untrained grasps: either a planned attempt (note "") or a named failure.
    assert row["note"] == "" or row["note"].split(":")[0] in (
        "no_feasible_grasp",
        "planner_failure",
    )
    # Seeded by the trial: the same env seed samples the same candidates.
    row2 = run_trial(
        policy, env, TrialSpec(stage=1, opposition="f2", seed=0, trial=0, env_seed=123, history="")
    )
    assert row2["note"] == row["note"] and row2["success"] == row["success"]
    with pytest.raises(ValueError, match="batch of 2"):
        policy.act_batch({"qpos": np.zeros((2, 23))})
    env.close()
    # A foreign file and a checkpoint loaded as the wrong method fail clearly.
    (tmp_path / "junk.safetensors").write_bytes(b"junk")
    with pytest.raises(CheckpointError):
        load_policy(tmp_path / "junk.safetensors")
    save_policy(policy, tmp_path / "p.safetensors", method="seqdiffuser")
    with pytest.raises(CheckpointError):
        load_policy(tmp_path / "p.safetensors", method="modex-bc")
    assert (
        train_main(
            [
                "--profile",
                "test",
                "--dataset",
                str(tmp_path / "missing"),
                "--out",
                str(tmp_path / "r2"),
            ]
        )
        == 2
    )


def test_note_breakdown_counts_planner_and_grasp_failures():
    from modex_policies.evaluation.report import note_breakdown

    rows = [
        {"stage": 1, "success": True, "note": ""},
        {"stage": 1, "success": False, "note": "planner_failure: RRTConnect found no path"},
        {"stage": 2, "success": False, "note": "no_feasible_grasp: unreachable 32"},
        {"stage": 2, "success": False, "note": ""},
    ]
    table = note_breakdown(rows)
    assert "| 1 | 1 (1 succeeded) | 0 (0 succeeded) | 1 (0 succeeded) |" in table
    assert "| 2 | 1 (0 succeeded) | 1 (0 succeeded) | 0 (0 succeeded) |" in table
    assert note_breakdown([{"stage": 1, "success": True, "note": ""}]) == ""
