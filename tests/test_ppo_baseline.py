"""PPO baseline (stable-baselines3): training starts outside the evaluation seeds, a short run
that logs, checkpoints and resumes, and the exported zoo policy equals SB3's deterministic
prediction without unpickling anything."""

import json

import numpy as np
import pytest
import torch

from baselines.ppo.config import PPO_SEED_BASE, get_profile
from baselines.ppo.env import make_training_env
from baselines.ppo.policy import PPOPolicy
from baselines.ppo.state import OldPPOStateError, PPOWorkspace
from baselines.ppo.train import (
    POLICY_FILE,
    STATE_FILE,
    export_from_state,
    main,
    resume_seed,
    train,
)
from modex_policies.core.checkpoint import load_policy
from modex_policies.core.state_io import StateFormatError, load_state

torch.set_num_threads(1)


def test_training_starts_draw_stages_and_move_seeds_out_of_the_evaluation_range():
    cfg = get_profile("test")
    env = make_training_env(cfg, {"point_cloud": False})
    seen = set()
    env.reset(seed=3)
    assert env.unwrapped.np_random_seed == PPO_SEED_BASE + 3
    for _ in range(12):
        _, info = env.reset()
        seen.add(info["stage"])
        if info["stage"] > 1:
            assert info["opposition"] not in info["history"]
    assert seen == {1, 2, 3}
    assert env.action_space.low.min() == -1.0 and env.action_space.high.max() == 1.0
    env.close()


def test_short_run_resumes_and_the_zoo_policy_equals_sb3(tmp_path):
    cfg = get_profile("test").replace(total_timesteps=32)
    kwargs = {"max_episode_steps": 8}
    model = train(cfg, tmp_path, env_kwargs=kwargs, subprocess=False)
    assert model.num_timesteps == 32 and (tmp_path / STATE_FILE).exists()
    model = train(
        cfg.replace(total_timesteps=64), tmp_path, resume=True, env_kwargs=kwargs, subprocess=False
    )
    assert model.num_timesteps == 64  # continued, not restarted
    # One state file of our format, nothing pickled beside it.
    state = load_state(tmp_path / STATE_FILE)
    assert state["extra"]["num_timesteps"] == 64
    assert not list(tmp_path.glob("*.zip")) and not list(tmp_path.glob("*.pkl"))
    # The saved normaliser statistics are the training VecNormalize's.
    norm = model.get_env()
    saved = state["attributes"]["normalizer"]
    np.testing.assert_array_equal(saved["obs_rms"]["qpos"]["mean"], norm.obs_rms["qpos"].mean)
    np.testing.assert_array_equal(saved["obs_rms"]["qpos"]["var"], norm.obs_rms["qpos"].var)
    assert saved["obs_rms"]["qpos"]["count"] == norm.obs_rms["qpos"].count
    assert saved["ret_rms"]["count"] == norm.ret_rms.count and saved["clip_obs"] == norm.clip_obs
    rows = (tmp_path / "log.csv").read_text().strip().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [32, 64]
    assert sum(int(r.split(",")[1]) for r in rows) == 64 // 8  # every 8-step episode logged
    policy = load_policy(tmp_path / POLICY_FILE, method="ppo")
    assert isinstance(policy, PPOPolicy)
    # its training envs' cloud sensor travels with it (here the env default)
    assert policy.point_cloud_cameras == ("depth_front", "depth_side")
    env = make_training_env(cfg, {"point_cloud": True})
    obs, _ = env.reset(seed=1)
    ours = policy.act(obs)
    batched = {k: v[None] for k, v in obs.items()}
    scaled, _ = model.predict(norm.normalize_obs(batched), deterministic=True)
    from gymnasium.wrappers import RescaleAction

    rescale = env.env  # Monitor(RescaleAction(...)): the wrapper training stepped through
    assert isinstance(rescale, RescaleAction)
    expect = rescale.action(np.clip(scaled[0], -1, 1))  # SB3 clips to the [-1, 1] box first
    np.testing.assert_allclose(ours, expect, rtol=1e-5, atol=1e-5)
    env.close()
    with pytest.raises(ValueError, match="point_cloud"):
        policy.act({k: v for k, v in obs.items() if k != "point_cloud"})


def test_sweep_report_picks_the_highest_late_return(tmp_path):
    """The sweep's choice reads training rollouts only: the second half's mean return."""
    import csv as _csv
    import json as _json

    from baselines.ppo import sweep
    from baselines.ppo.train import LOG_FIELDS

    returns = {
        sweep.GRID[0]: [5, 6, 7, 8],
        sweep.GRID[1]: [20, 1, 1, 1],
        sweep.GRID[2]: [1, 2, 9, 9],
    }
    for (lsi, ent), rets in returns.items():
        folder = sweep.point_dir(tmp_path, lsi, ent)
        folder.mkdir(parents=True)
        with (folder / "log.csv").open("w", newline="") as f:
            w = _csv.DictWriter(f, LOG_FIELDS)
            w.writeheader()
            for k, r in enumerate(rets):
                w.writerow(
                    {
                        **dict.fromkeys(LOG_FIELDS, 0.0),
                        "env_steps": 2048 * (k + 1),
                        "return_mean": r,
                    }
                )
        (folder / "wall.json").write_text(_json.dumps({"wall_s": 10.0}))
        (folder / "done.json").write_text(_json.dumps({"timesteps": 2048 * 4}))
    unfinished = sweep.point_dir(tmp_path, *sweep.GRID[3])  # started, not done: not ranked
    unfinished.mkdir()
    (unfinished / "log.csv").write_text(
        (sweep.point_dir(tmp_path, *sweep.GRID[2]) / "log.csv").read_text().replace("9", "99")
    )
    result = sweep.report(tmp_path)
    assert len(result["points"]) == 3
    chosen = result["chosen"]
    assert (chosen["log_std_init"], chosen["ent_coef"]) == sweep.GRID[
        2
    ]  # late mean 9 beats 7.5 and 1
    assert chosen["steps_per_s"] == 2048 * 4 / 10.0
    assert "**(chosen)**" in (tmp_path / "sweep.md").read_text()


def test_checkpoints_follow_the_update_and_a_resume_draws_fresh_starts(tmp_path, monkeypatch):
    """A checkpoint holds the weights after the update of every rollout it counts; a resumed
    run continues on seeds of its own (SB3's load would replay step 0's starts); a resume
    with another algorithm config, or a fresh run over a run, is refused."""

    saves = []
    real_save = PPOWorkspace.save_checkpoint

    def recording_save(ws):
        saves.append((ws.model.num_timesteps, ws.model._n_updates))
        real_save(ws)

    monkeypatch.setattr(PPOWorkspace, "save_checkpoint", recording_save)
    cfg = get_profile("test").replace(total_timesteps=64, checkpoint_every=32)
    rollout = cfg.n_steps * cfg.n_envs
    kwargs = {"max_episode_steps": 8}
    model = train(cfg, tmp_path, env_kwargs=kwargs, subprocess=False)
    first_seeds = [e.unwrapped.np_random_seed for e in model.get_env().venv.envs]
    assert first_seeds == [PPO_SEED_BASE + cfg.seed * 1000 + r for r in range(cfg.n_envs)]
    assert [s for s, _ in saves] == [32, 64]  # at rollout 2's start, and at the end
    assert all(n == s // rollout * cfg.n_epochs for s, n in saves)  # after that rollout's update
    model = train(
        cfg.replace(total_timesteps=96), tmp_path, resume=True, env_kwargs=kwargs, subprocess=False
    )
    resumed_seeds = [e.unwrapped.np_random_seed for e in model.get_env().venv.envs]
    assert resumed_seeds == [PPO_SEED_BASE + resume_seed(cfg, 64) + r for r in range(cfg.n_envs)]
    assert not set(resumed_seeds) & set(first_seeds)
    assert resume_seed(cfg, 64) >= 10**6 > 1000 * 100 + cfg.n_envs  # above fresh runs and the sweep
    with pytest.raises(ValueError, match="ent_coef"):
        train(
            cfg.replace(total_timesteps=128, ent_coef=0.1),
            tmp_path,
            resume=True,
            env_kwargs=kwargs,
            subprocess=False,
        )
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg, tmp_path, env_kwargs=kwargs, subprocess=False)
    # The export from the saved state alone equals the run's own export.
    shipped = load_policy(tmp_path / POLICY_FILE, method="ppo").state_dict()
    again_policy = load_policy(export_from_state(tmp_path), method="ppo")
    assert again_policy.point_cloud_cameras == ("depth_front", "depth_side")
    again = again_policy.state_dict()
    assert shipped.keys() == again.keys()
    for k in shipped:
        assert torch.equal(shipped[k], again[k]), k
    with pytest.raises(FileNotFoundError, match="ppo_state.safetensors missing"):
        export_from_state(tmp_path / "empty")
    # A resumed run's optimiser continues from the saved moments, not from zero.
    opt = load_state(tmp_path / STATE_FILE)["attributes"]["optimizer"]
    assert opt["state"] and all(torch.any(v["exp_avg"] != 0) for v in opt["state"].values())


def test_an_sb3_state_without_the_action_head_is_refused():
    from baselines.ppo.policy import build_sb3_policy

    cfg = get_profile("test")
    state = {
        k: v
        for k, v in build_sb3_policy(cfg).state_dict().items()
        if not k.startswith("action_net.")
    }
    with pytest.raises(ValueError, match="action_net"):
        PPOPolicy(cfg).load_sb3_state(state)


class _Planted:
    """Unpickling this touches ``marker``: what a planted file would run."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _plant_old_layout(folder, marker):
    """A run folder of the earlier layout whose pickles run code when loaded."""
    import pickle
    import zipfile

    folder.mkdir(parents=True, exist_ok=True)
    payload = pickle.dumps(_Planted(marker))
    for name in ("vecnormalize.pkl", "vecnormalize.64.pkl"):
        (folder / name).write_bytes(payload)
    for name in ("ppo_state.zip", "ppo_state.64.zip"):
        with zipfile.ZipFile(folder / name, "w") as z:
            z.writestr("data", payload)
            z.writestr("policy.pth", payload)
    pointer = {
        "num_timesteps": 64,
        "state": "ppo_state.64.zip",
        "vecnormalize": "vecnormalize.64.pkl",
    }
    (folder / "checkpoint.json").write_text(json.dumps(pointer))
    (folder / "config.json").write_text(get_profile("test").to_json())


def test_a_planted_pickle_in_an_old_run_folder_never_runs(tmp_path, capsys):
    """``--resume`` and ``--export`` of a folder of the pickling layout refuse it with the
    old-format error (retrain), and nothing in it is unpickled: the marker never appears."""
    run, marker = tmp_path / "run", tmp_path / "pwned"
    _plant_old_layout(run, marker)
    for flags in (["--resume"], ["--export"], []):
        assert main(["--profile", "test", "--out", str(run), *flags]) == 2, flags
        err = capsys.readouterr().err
        assert "old format" in err and "Retrain" in err and "--overwrite" in err, err
        assert not marker.exists(), flags
    with pytest.raises(OldPPOStateError, match="unpickling a file can run code"):
        train(get_profile("test"), run, resume=True, subprocess=False)
    with pytest.raises(OldPPOStateError):
        export_from_state(run)
    assert not marker.exists()
    assert (run / "vecnormalize.64.pkl").exists()  # refused, not deleted


def test_an_unreadable_state_is_a_clear_error_never_a_fresh_start(tmp_path):
    (tmp_path / STATE_FILE).write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json")
    with pytest.raises(StateFormatError, match="not a training state"):
        export_from_state(tmp_path)
    with pytest.raises(StateFormatError):
        train(get_profile("test"), tmp_path, resume=True, subprocess=False)
    with pytest.raises(FileExistsError, match="--resume"):  # nor is it overwritten silently
        train(get_profile("test"), tmp_path, subprocess=False)
