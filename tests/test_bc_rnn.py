"""BC-RNN baseline: robomimic defaults, sequence windows, the GMM likelihood goes up, a policy
trained on one trajectory replays it through the zoo interface, hidden-state resets, checkpoint
round trip by method name, bad input."""

import numpy as np
import pytest
import torch

from baselines.bc_rnn.config import PROFILES, get_profile
from baselines.bc_rnn.policy import BCRNNPolicy
from baselines.bc_rnn.train import main
from modex_policies.core.checkpoint import CheckpointError, load_policy, save_policy
from seqgrasp_env.data.episodes import SequenceWindows, synthetic_episodes

torch.set_num_threads(1)


def test_paper_profile_is_robomimics_bc_rnn():
    prof = PROFILES["paper"]
    p, t = prof.policy, prof.train
    # robomimic's machine-generated-data setting (no GMM: the expert is scripted) for
    # non-low-dim observations (1000 units: the observation is a point cloud)
    assert (p.rnn_layers, p.rnn_hidden, p.seq_len, p.head) == (2, 1000, 10, "deterministic")
    assert PROFILES["cpu"].policy == p
    g = PROFILES["cpu-gmm"].policy
    assert (g.head, g.gmm_modes, g.gmm_min_std) == ("gmm", 5, 1e-4)
    assert (t.lr, t.batch_size, t.use_ema, t.lr_schedule, t.weight_decay) == (
        1e-4,
        100,
        False,
        "constant",
        0.0,
    )


def test_sequence_windows_pad_the_end():
    eps = synthetic_episodes(n_episodes=1, length=5, n_points=8)
    w = SequenceWindows(eps, 3)
    assert len(w) == 5
    last = w[4]
    np.testing.assert_array_equal(last["action"], eps[0].actions[[4, 4, 4]])
    np.testing.assert_array_equal(w[1]["obs"]["qpos"], eps[0].observations["qpos"][[1, 2, 3]])
    assert w.batch(np.array([0, 2]))["action"].shape == (2, 3, 22)


@pytest.mark.parametrize("head", ["gmm", "deterministic"])
def test_training_fits_one_trajectory_and_the_rollout_replays_it(tmp_path, head):
    eps = synthetic_episodes(n_episodes=1, length=12, n_points=16)
    prof = get_profile("test")
    import dataclasses

    train = dataclasses.replace(prof.train, steps=300, checkpoint_every=300, log_every=50)
    from modex_policies.core.training import BCTrainer

    tr = BCTrainer(
        prof.policy.replace(head=head), train, eps, tmp_path, method="bc-rnn", show_progress=False
    )
    first = tr.train_step()["loss"]
    tr.run()
    policy = load_policy(tmp_path / "policy.safetensors", method="bc-rnn")
    assert isinstance(policy, BCRNNPolicy) and policy.method == "bc-rnn"
    last = tr.policy.compute_loss(tr.windows.batch(np.arange(len(tr.windows))))[0].item()
    if head == "gmm":
        assert last < first - 5  # the NLL of a deterministic trajectory falls a lot
    else:
        assert last < 0.05 * first  # the squared error falls by more than 20x
    policy.reset()
    ep = eps[0]
    errs = []
    for t in range(ep.length):
        obs = {k: v[t] for k, v in ep.observations.items()}
        errs.append(np.abs(policy.act(obs) - ep.actions[t])[:3].max())
    assert np.median(errs) < 0.02  # metres: the hand path is replayed


def test_hidden_state_resets_per_env_and_every_seq_len():
    torch.manual_seed(0)
    prof = get_profile("test")
    # one mode: with low-noise evaluation the action is then a deterministic function of the
    # hidden state (several modes would be drawn at random per env)
    policy = BCRNNPolicy(prof.policy.replace(gmm_modes=1)).eval()
    eps = synthetic_episodes(n_episodes=2, length=6, n_points=16)
    policy.fit_normalizer(eps)
    obs = {k: np.stack([eps[0].observations[k][0]] * 2) for k in eps[0].observations}
    a0 = policy.act_batch(obs)
    np.testing.assert_allclose(a0[0], a0[1], atol=3e-3)  # same obs, fresh state, low noise
    policy.act_batch(obs)
    policy.reset(env_ids=[1])
    a = policy.act_batch(obs)
    # env 1 starts again (its output equals a fresh step), env 0 carries its state
    np.testing.assert_allclose(a[1], a0[1], atol=3e-3)
    assert not np.allclose(a[0], a0[0], atol=3e-3)
    for _ in range(prof.policy.seq_len - 3):
        policy.act_batch(obs)
    a = policy.act_batch(obs)  # env 0 at step seq_len: hidden state reset (robomimic rnn_horizon)
    np.testing.assert_allclose(a[0], a0[0], atol=3e-3)
    with pytest.raises(ValueError, match="tracks 2"):
        policy.act_batch({k: v[:1] for k, v in obs.items()})


def test_deterministic_head_rollout_equals_the_training_forward():
    """act_batch step by step gives the same actions as the sequence forward of training, for a
    window that starts at a hidden-state reset (the rollout path and the loss see one model)."""
    torch.manual_seed(0)
    prof = get_profile("test")
    policy = BCRNNPolicy(prof.policy.replace(head="deterministic")).eval()
    ep = synthetic_episodes(n_episodes=1, length=prof.policy.seq_len, n_points=16)[0]
    policy.fit_normalizer([ep])
    policy.reset()
    stepped = np.stack(
        [policy.act({k: v[t] for k, v in ep.observations.items()}) for t in range(ep.length)]
    )
    obs = {k: torch.from_numpy(v[None, : ep.length]) for k, v in ep.observations.items()}
    with torch.no_grad():
        out, _ = policy.rnn(policy.encode(obs))
        seq = policy.action_normalizer.unnormalize(policy.deterministic_action(out))[0].numpy()
    np.testing.assert_allclose(stepped, seq, atol=1e-5)
    with pytest.raises(ValueError, match="head"):
        prof.policy.replace(head="flow")


def test_window_rollout_equals_the_training_forward_over_the_last_steps():
    """The ``window`` variant: step t's action is the training forward's last output over
    steps max(0, t - L + 1) .. t from a zero state, per env, also after one env is reset."""
    torch.manual_seed(0)
    prof = get_profile("test")
    length = prof.policy.seq_len
    policy = BCRNNPolicy(prof.policy.replace(head="deterministic", rollout="window")).eval()
    eps = synthetic_episodes(n_episodes=2, length=2 * length + 3, n_points=16)
    policy.fit_normalizer(eps)

    def forward(ep, lo, hi):
        obs = {k: torch.from_numpy(v[None, lo : hi + 1]) for k, v in ep.observations.items()}
        with torch.no_grad():
            out, _ = policy.rnn(policy.encode(obs))
            act = policy.deterministic_action(out)[0, -1]
            return policy.action_normalizer.unnormalize(act).numpy()

    restart = length + 2  # env 1 starts episode 0 again here
    policy.reset()
    for t in range(eps[0].length):
        t1 = t if t < restart else t - restart
        obs = {k: np.stack([eps[0].observations[k][t], eps[1 - (t >= restart)].observations[k][t1]])
               for k in eps[0].observations}  # fmt: skip
        if t == restart:
            policy.reset(env_ids=[1])
        a = policy.act_batch(obs)
        np.testing.assert_allclose(a[0], forward(eps[0], max(0, t - length + 1), t), atol=1e-5)
        ep1 = eps[1] if t < restart else eps[0]
        np.testing.assert_allclose(a[1], forward(ep1, max(0, t1 - length + 1), t1), atol=1e-5)
    with pytest.raises(ValueError, match="rollout"):
        prof.policy.replace(rollout="sliding")


def test_checkpoints_and_bad_input(tmp_path):
    torch.manual_seed(0)
    policy = BCRNNPolicy(get_profile("test").policy)
    with pytest.raises(RuntimeError, match="not fitted"):
        policy.act_batch(
            {k: v[:1] for k, v in synthetic_episodes(1, 3, 16)[0].observations.items()}
        )
    policy.fit_normalizer(synthetic_episodes(1, 5, 16))
    save_policy(policy, tmp_path / "p.safetensors", method="bc-rnn")
    with pytest.raises(CheckpointError, match="not a MoDex"):
        load_policy(tmp_path / "p.safetensors", method="modex-bc")
    assert (
        main(
            [
                "--profile",
                "test",
                "--out",
                str(tmp_path / "r"),
                "--dataset",
                str(tmp_path / "missing"),
            ]
        )
        == 2
    )
