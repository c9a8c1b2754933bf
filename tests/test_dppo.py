"""DPPO pieces: denoising discount and clip schedule indexing, GAE, the batched DDIM Gaussian,
DPPO's log-probability, the clipped surrogate, the reward scaler, the episode draws, and the
trainer: ratio 1 before any update, log-probs on the recorded chain, exact resume after
SIGKILL, a partial (K' < S) fine-tune, bad input."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import save_tiny_modex_bc

from modex_policies.core.checkpoint import load_policy, save_policy
from modex_policies.core.state_io import load_state
from modex_policies.evaluation.protocol import EvalConfig, trial_specs
from modex_policies.modex.dppo import (
    FINETUNE_SEED_BASE,
    DPPOConfig,
    RunningRewardScaler,
    clip_coefficient,
    denoising_discount,
    episode_specs,
    gae_advantages,
    get_dppo_profile,
    ppo_policy_loss,
    step_log_prob,
)
from modex_policies.modex.finetune import (
    DPPO_CONFIG_KEY,
    POLICY_FILE,
    REWARD_WITHOUT_KEY,
    STATE_FILE,
    DPPOTrainer,
    export_policy,
    main,
)
from modex_policies.modex.scheduler import DiffusionSchedule, ddim_step_gaussian_batched
from seqgrasp_env.protocol import feasible_histories

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def init_ckpt(tmp_path_factory):
    """A tiny MoDex-BC checkpoint (test profile, 5 DDIM steps, Tp 8, Ta 4)."""
    return save_tiny_modex_bc(tmp_path_factory.mktemp("init") / "bc.safetensors")


def tiny_cfg(**changes):
    return get_dppo_profile("test").replace(**changes)


def finetune_tiny(cfg, init, out):
    """Run ``cfg`` to its last iteration on the env without point clouds (fast)."""
    tr = DPPOTrainer(cfg, init, out, show_progress=False, env_kwargs={"point_cloud": False})
    try:
        tr.run()
    finally:
        tr.close()


# ---- pure pieces -----------------------------------------------------------------------------


def test_denoising_discount_gives_the_clean_step_weight_one():
    k = torch.arange(4)
    w = denoising_discount(k, 4, 0.9)
    assert w[-1] == 1.0  # k = K'-1: the last, clean step
    assert w[0] == pytest.approx(0.9**3)  # the noisiest fine-tuned step
    assert torch.all(w[1:] > w[:-1])


def test_clip_schedule_rises_from_base_to_final():
    k = torch.arange(5)
    c = clip_coefficient(k, 5, base=0.001, final=0.01, rate=3.0)
    assert c[0] == pytest.approx(0.001) and c[-1] == pytest.approx(0.01)
    assert torch.all(c[1:] > c[:-1])
    assert clip_coefficient(torch.zeros(1), 1, 0.001, 0.01, 3.0).item() == pytest.approx(0.01)


def test_gae_matches_a_hand_computation_and_stops_at_done():
    rewards = np.array([[1.0], [0.0], [2.0]])
    values = np.array([[0.5], [0.2], [0.1]])
    dones = np.array([[False], [True], [True]])
    adv, ret = gae_advantages(rewards, values, dones, np.array([9.0]), gamma=0.9, lam=0.8)
    d2 = 2.0 - 0.1  # done: no bootstrap from next_values = 9
    d1 = 0.0 - 0.2
    d0 = 1.0 + 0.9 * 0.2 - 0.5
    assert adv[2, 0] == pytest.approx(d2)
    assert adv[1, 0] == pytest.approx(d1)  # episode ended at t=1: nothing from t=2 flows back
    assert adv[0, 0] == pytest.approx(d0 + 0.9 * 0.8 * d1)
    np.testing.assert_allclose(ret, adv + values)


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_batched_ddim_gaussian_equals_the_scalar_step(prediction_type, eta):
    sched = DiffusionSchedule(100, 10)
    g = torch.Generator().manual_seed(0)
    t = sched.timesteps[torch.tensor([0, 3, 9, 5])]
    x = torch.randn(4, 6, 3, generator=g)
    out = torch.randn(4, 6, 3, generator=g)
    mean, std = ddim_step_gaussian_batched(sched, x, out, t, eta, prediction_type)
    for i in range(4):
        ref = sched.ddim_step_gaussian(
            x[i : i + 1], out[i : i + 1], int(t[i]), eta, prediction_type
        )
        torch.testing.assert_close(mean[i : i + 1], ref.mean)
        assert std[i].item() == pytest.approx(float(ref.std), abs=1e-7)
    assert std[2].item() == 0.0  # the last DDIM step (t = 0) is deterministic


def test_step_log_prob_is_the_floored_gaussian_averaged_over_executed_actions():
    g = torch.Generator().manual_seed(1)
    mean = torch.randn(3, 8, 2, generator=g)
    x = mean + 0.05 * torch.randn(3, 8, 2, generator=g)
    std = torch.tensor([0.0, 0.2, 0.5])
    lp = step_log_prob(x, mean, std, min_std=0.1, n_exec=4, clamp=(-50.0, 50.0))
    for i, s in enumerate([0.1, 0.2, 0.5]):  # std 0 floored at 0.1
        ref = torch.distributions.Normal(mean[i], s).log_prob(x[i])[:4].mean()
        assert lp[i].item() == pytest.approx(ref.item(), rel=1e-5)
    far = step_log_prob(mean + 10, mean, std, 0.1, 4, clamp=(-5.0, 2.0))
    assert torch.all(far == -5.0)  # DPPO's clamp


def test_ppo_loss_at_ratio_one_and_its_clipping():
    adv = torch.tensor([1.0, -2.0, 0.5])
    lp = torch.tensor([-1.0, -0.5, -2.0])
    res = ppo_policy_loss(lp, lp, adv, torch.full((3,), 0.01))
    assert res.loss.item() == pytest.approx(-adv.mean().item())
    assert res.approx_kl == 0.0 and res.clip_fraction == 0.0
    new = torch.tensor([0.2], requires_grad=True)  # ratio e^0.2 > 1 + clip with adv > 0
    ppo_policy_loss(new, torch.zeros(1), torch.ones(1), torch.full((1,), 0.01)).loss.backward()
    assert new.grad.item() == 0.0  # the clipped branch gives no gradient


def test_reward_scaler_resumes_exactly():
    rng = np.random.default_rng(0)
    a = RunningRewardScaler(2, 0.99)
    firsts = np.zeros((2, 5), bool)
    firsts[:, 0] = True
    a(rng.normal(size=(2, 5)), firsts)
    b = RunningRewardScaler(2, 0.99)
    b.load_state_dict(a.state_dict())
    r = rng.normal(size=(2, 5))
    np.testing.assert_array_equal(a(r, firsts), b(r, firsts))
    assert a.var != 1.0


def test_episode_specs_stay_outside_the_evaluation_and_draw_feasible_histories():
    cfg = DPPOConfig(n_envs=64, seed=3)
    specs = episode_specs(cfg, iteration=7)
    assert specs == episode_specs(cfg, iteration=7)  # a pure function of (seed, iteration)
    assert [s.env_seed for s in specs] != [s.env_seed for s in episode_specs(cfg, 8)]
    eval_seeds = {s.env_seed for s in trial_specs(EvalConfig(seeds=(0, 1, 2)))}
    assert all(s.env_seed >= FINETUNE_SEED_BASE for s in specs)
    assert not eval_seeds & {s.env_seed for s in specs}
    assert {s.stage for s in specs} == {1, 2, 3}
    for s in specs:
        if s.stage == 1:
            assert s.history is None
        else:
            assert s.history in [tuple(h) for h in feasible_histories(s.stage, s.opposition)]
    assert all(s.history is None for s in episode_specs(cfg.replace(starts="all"), 7))


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="unknown reward terms"):
        DPPOConfig(reward_without=("grip",))
    with pytest.raises(ValueError, match="starts"):
        DPPOConfig(starts="some")
    with pytest.raises(ValueError, match="min_logprob_std"):
        DPPOConfig(min_logprob_std=0.0)
    from modex_policies.modex.finetune import config_from_args, parse_args

    args = parse_args(
        [
            "--init",
            "x",
            "--out",
            "y",
            "--batch-size",
            "3040",
            "--actor-lr",
            "3e-6",
            "--update-epochs",
            "2",
        ]
    )
    cfg = config_from_args(args)
    assert (cfg.batch_size, cfg.actor_lr, cfg.update_epochs) == (3040, 3e-6, 2)
    with pytest.raises(ValueError, match="batch_size"):
        config_from_args(parse_args(["--init", "x", "--out", "y", "--batch-size", "0"]))


# ---- the trainer -------------------------------------------------------------------------------


def test_recorded_chain_logprobs_and_first_update_ratio(init_ckpt, tmp_path):
    tr = DPPOTrainer(
        tiny_cfg(),
        init_ckpt,
        tmp_path / "run",
        show_progress=False,
        env_kwargs={"point_cloud": False},
    )
    try:
        ro = tr.rollout()
        t_len, n = ro.rewards.shape
        assert ro.chains.shape[:3] == (t_len, n, tr.cfg.ft_denoising_steps + 1)
        assert ro.valid.all() and ro.dones[-1].all()  # 12 steps = 3 decisions of 4
        # The update's log-prob of fine-tuned step k scores chain[k+1] under the Gaussian of
        # DDIM step s0 + k from chain[k]: recompute that Gaussian the sampler's way.
        a, k = tr.actor, 1
        s0 = a.config.num_inference_steps - tr.cfg.ft_denoising_steps
        dec = torch.arange(n)
        x_prev = ro.chains[0, :, k]
        from modex_policies.modex.policy import Condition

        cond = Condition(ro.cond[0], ro.opposition[0])
        ref = a.step_gaussian(cond, x_prev, int(a.schedule.timesteps[s0 + k]), eta=tr.cfg.ddim_eta)
        expect = step_log_prob(
            ro.chains[0, :, k + 1],
            ref.mean,
            ref.std.expand(n),
            tr.cfg.min_logprob_std,
            a.config.n_action_steps,
            tr.cfg.logprob_clamp,
        )
        with torch.no_grad():
            got = tr._new_logprob(ro, dec, torch.full((n,), k))
        torch.testing.assert_close(got, expect)
        # the sampled chain came from those means with at least the floored std
        assert torch.all(
            (ro.chains[0, :, k + 1] - ref.mean).abs() <= 3 * max(float(ref.std), 0.1) + 1e-5
        )
        upd = tr.update(ro)  # iteration 0: critic warm-up, the policy's ratio is exactly 1
        assert upd["actor_updated"] == 0 and upd["approx_kl"] == pytest.approx(0.0, abs=1e-7)
        assert upd["ratio_mean"] == pytest.approx(1.0, abs=1e-6)
    finally:
        tr.close()


def test_executing_the_whole_chunk_rolls_out_and_updates(init_ckpt, tmp_path):
    """T_a = T_p (the cpu profile's MoDex-BC executes its whole chunk): a 12-step stage is 2
    decisions of 8 (the last one cut to 4 steps by the horizon), and the update is finite."""
    from modex_policies.core.checkpoint import convert_policy

    whole = tmp_path / "whole.safetensors"
    convert_policy(init_ckpt, whole, None, n_action_steps=8)  # the tiny init's T_p
    # 2 decisions x 2 envs x 2 fine-tuned steps = 8 pairs: minibatches of 3 give 2 per epoch
    tr = DPPOTrainer(
        tiny_cfg(batch_size=3),
        whole,
        tmp_path / "run",
        show_progress=False,
        env_kwargs={"point_cloud": False},
    )
    try:
        assert tr.actor.config.n_action_steps == tr.actor.config.horizon == 8
        ro = tr.rollout()
        assert ro.rewards.shape == (2, tr.cfg.n_envs) and ro.valid.all() and ro.dones[-1].all()
        tr.update(ro)  # iteration 0: the critic's warm-up
        tr.iteration += 1  # as run() does between iterations
        upd = tr.update(tr.rollout())  # the actor's first update
        assert upd["actor_updated"] == 1
        # the minibatch count is pairs // batch_size (remainder skipped), one actor step each
        pairs = 2 * tr.cfg.n_envs * tr.cfg.ft_denoising_steps
        assert upd["minibatches"] == pairs // tr.cfg.batch_size == 2
        assert upd["actor_steps"] == upd["epochs_run"] * upd["minibatches"]
        assert all(np.isfinite(float(v)) for k, v in upd.items() if k != "bc_loss")  # bc off
    finally:
        tr.close()


@pytest.mark.parametrize("without", [(), ("grasp",), ("grasp", "maintain")])
def test_saved_policy_records_its_reward_ablation_and_init(init_ckpt, tmp_path, without):
    """A MoDex file says which fine-tune it is: Table 2's reward ablations differ from MoDex only
    by the switched-off terms, so the file records them (empty for the full r_base) beside its
    init's hash."""
    import hashlib

    from modex_policies.core.checkpoint import checkpoint_facts, checkpoint_metadata

    tr = DPPOTrainer(
        tiny_cfg(reward_without=without),
        init_ckpt,
        tmp_path / "run",
        show_progress=False,
        env_kwargs={"point_cloud": False},
    )
    try:
        tr.save_checkpoint()
    finally:
        tr.close()
    meta = checkpoint_metadata(tmp_path / "run" / POLICY_FILE)
    assert meta[REWARD_WITHOUT_KEY] == ",".join(without)
    init_sha = hashlib.sha256(Path(init_ckpt).read_bytes()).hexdigest()
    assert meta["init_sha256"] == init_sha and meta["dppo_iteration"] == "0"
    saved_cfg = json.loads(meta[DPPO_CONFIG_KEY])
    assert saved_cfg["batch_size"] == tr.cfg.batch_size and saved_cfg["seed"] == tr.cfg.seed
    assert tuple(saved_cfg["reward_without"]) == without
    # checkpoint_facts keeps the fine-tune's config apart from the policy's (both have ddim_eta)
    facts = checkpoint_facts(tmp_path / "run" / POLICY_FILE)
    assert facts["dppo.batch_size"] == tr.cfg.batch_size
    assert (
        facts["dppo.ddim_eta"] == tr.cfg.ddim_eta and facts["ddim_eta"] == tr.actor.config.ddim_eta
    )


def test_export_writes_the_runs_weights_with_this_codes_metadata(init_ckpt, tmp_path):
    """``--export`` rebuilds a run's policy from its state (init + fine-tuned tensors) without
    training: same weights as the run's own policy file, the metadata of today's code; the
    wrong init or a folder without a state is refused."""
    from safetensors.torch import load_file

    from modex_policies.core.checkpoint import checkpoint_metadata

    run = tmp_path / "run"
    tr = DPPOTrainer(
        tiny_cfg(reward_without=("maintain",)),
        init_ckpt,
        run,
        show_progress=False,
        env_kwargs={"point_cloud": False},
    )
    try:
        with torch.no_grad():  # a state that differs from the init, as after an update
            for q in tr.trainable:
                q.add_(0.01 * torch.randn_like(q))
        tr.iteration = 3
        tr.save_checkpoint()
    finally:
        tr.close()
    dst = tmp_path / "exported.safetensors"
    assert main(["--init", str(init_ckpt), "--out", str(run), "--export", str(dst)]) == 0
    ours, theirs = load_file(dst), load_file(run / POLICY_FILE)
    assert ours.keys() == theirs.keys()
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)
    meta, want = checkpoint_metadata(dst), checkpoint_metadata(run / POLICY_FILE)
    for key in ("dppo_iteration", "init_sha256", REWARD_WITHOUT_KEY, DPPO_CONFIG_KEY, "method"):
        assert meta[key] == want[key], key
    assert meta["dppo_iteration"] == "3" and meta[REWARD_WITHOUT_KEY] == "maintain"
    other = tmp_path / "other_init.safetensors"
    other.write_bytes(Path(init_ckpt).read_bytes() + b" ")  # another file: another hash
    assert main(["--init", str(other), "--out", str(run), "--export", str(dst)]) == 2
    assert (
        main(["--init", str(init_ckpt), "--out", str(tmp_path / "none"), "--export", str(dst)]) == 2
    )


def _same_state(a, b):
    sa, sb = load_state(a / STATE_FILE), load_state(b / STATE_FILE)
    assert sa["extra"]["iteration"] == sb["extra"]["iteration"]
    for name, v in sa["extra"]["actor_trainable"].items():
        torch.testing.assert_close(v, sb["extra"]["actor_trainable"][name], rtol=0, atol=0)
    sa, sb = sa["attributes"], sb["attributes"]
    for name, v in sa["critic"].items():
        torch.testing.assert_close(v, sb["critic"][name], rtol=0, atol=0)
    assert sa["scaler"]["var"] == sb["scaler"]["var"]


def test_resume_after_sigkill_equals_an_uninterrupted_run(init_ckpt, tmp_path):
    args = ["--init", str(init_ckpt), "--profile", "test", "--iterations", "4", "--no-progress"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "modex_policies.finetune", *args, "--out", str(killed)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 120
    while not (killed / STATE_FILE).exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    killed_at = load_state(killed / STATE_FILE)["extra"]["iteration"]
    assert 0 < killed_at < 4  # really interrupted mid-run
    # An override that differs from the run's saved config is refused, not silently ignored.
    assert main([*args, "--out", str(killed), "--resume", "--batch-size", "7"]) == 2
    assert load_state(killed / STATE_FILE)["extra"]["iteration"] == killed_at  # nothing touched
    assert main([*args, "--out", str(killed), "--resume"]) == 0
    assert main([*args, "--out", str(tmp_path / "straight")]) == 0
    _same_state(tmp_path / "straight", killed)
    rows = (killed / "log.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "1", "2", "3"]  # no duplicated rows
    policy = load_policy(killed / "policy.safetensors", method="modex")
    assert policy.method == "modex"


def test_partial_finetune_tunes_only_the_last_steps(init_ckpt, tmp_path):
    cfg = tiny_cfg(ft_denoising_steps=2, iterations=2, n_critic_warmup_itr=0, actor_lr=1e-3)
    finetune_tiny(cfg, init_ckpt, tmp_path / "run")
    base = load_policy(init_ckpt)
    tuned = load_policy(tmp_path / "run" / "policy.safetensors", method="modex")
    assert tuned.config.finetuned_steps == 2 and tuned.unet_ft is not None
    for (_n, p), q in zip(
        base.unet.state_dict().items(), tuned.unet.state_dict().values(), strict=False
    ):
        torch.testing.assert_close(p, q, rtol=0, atol=0)  # the first S - K' steps: frozen
    moved = any(
        not torch.equal(p, q)
        for p, q in zip(
            base.unet.state_dict().values(), tuned.unet_ft.state_dict().values(), strict=False
        )
    )
    assert moved
    assert [tuned.denoiser(s) is tuned.unet_ft for s in range(5)] == [
        False,
        False,
        False,
        True,
        True,
    ]


def test_unet_parts_trains_only_those_parts(init_ckpt, tmp_path):
    """unet_parts = ("up", "final"): after two actor iterations those parts moved, every other
    U-Net and encoder parameter is bit-identical to the pre-trained one, and the resume state
    holds only the trained parts."""
    cfg = tiny_cfg(
        unet_parts=("up", "final"),
        ft_denoising_steps=5,
        iterations=2,
        n_critic_warmup_itr=0,
        actor_lr=1e-3,
    )  # K' = S: one U-Net
    finetune_tiny(cfg, init_ckpt, tmp_path / "run")
    base = load_policy(init_ckpt).state_dict()
    tuned = load_policy(tmp_path / "run" / "policy.safetensors", method="modex").state_dict()
    trained = lambda n: n.startswith(("unet.up.", "unet.final."))  # noqa: E731
    for name, value in base.items():
        if not trained(name):
            torch.testing.assert_close(tuned[name], value, rtol=0, atol=0, msg=name)
    for part in ("unet.up.", "unet.final."):
        assert any(not torch.equal(tuned[n], v) for n, v in base.items() if n.startswith(part)), (
            part
        )
    saved = load_state(tmp_path / "run" / STATE_FILE)["extra"]["actor_trainable"]
    assert saved and all(trained(n) for n in saved)
    with pytest.raises(ValueError, match="unknown U-Net parts"):
        DPPOConfig(unet_parts=("decoder",))


def test_bad_input_is_refused_clearly(init_ckpt, tmp_path, capsys):
    from seqgrasp_env.bank import default_eval_bank_path

    with pytest.raises(ValueError, match="ft_denoising_steps = 9"):
        DPPOTrainer(tiny_cfg(ft_denoising_steps=9), init_ckpt, tmp_path / "a", show_progress=False)
    with pytest.raises(ValueError, match="evaluation bank"):
        DPPOTrainer(
            tiny_cfg(),
            init_ckpt,
            tmp_path / "b",
            show_progress=False,
            env_kwargs={"init_state_bank": default_eval_bank_path()},
        )
    bogus = tmp_path / "bogus.safetensors"
    bogus.write_bytes(b"not a checkpoint")
    assert main(["--init", str(bogus), "--profile", "test", "--out", str(tmp_path / "c")]) == 2
    assert "bogus.safetensors" in capsys.readouterr().err
    # resuming with another --init than the run started from
    assert (
        main(
            [
                "--init",
                str(init_ckpt),
                "--profile",
                "test",
                "--iterations",
                "1",
                "--out",
                str(tmp_path / "d"),
                "--no-progress",
            ]
        )
        == 0
    )
    other = tmp_path / "other.safetensors"
    torch.manual_seed(5)
    p = load_policy(init_ckpt)
    with torch.no_grad():
        next(p.unet.parameters()).add_(1.0)
    save_policy(p, other, method="modex-bc")
    assert (
        main(
            [
                "--init",
                str(other),
                "--profile",
                "test",
                "--iterations",
                "2",
                "--out",
                str(tmp_path / "d"),
                "--resume",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "not the checkpoint this run started from" in capsys.readouterr().err


def test_learning_curve_pools_episodes_and_writes_a_png(tmp_path):
    from modex_policies.modex.curves import plot_learning_curve, pooled_success, read_curves
    from modex_policies.modex.finetune import LOG_FIELDS

    path = tmp_path / "log.csv"
    rows = [dict.fromkeys(LOG_FIELDS, 0.0) for _ in range(3)]
    for i, (n1, s1) in enumerate([(2, 0.5), (0, float("nan")), (1, 1.0)]):
        rows[i].update(
            iteration=i,
            env_steps=100 * (i + 1),
            episodes_stage1=n1,
            success_stage1=s1,
            approx_kl=1e-3,
            clip_fraction=0.1,
        )
    import csv

    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, LOG_FIELDS)
        w.writeheader()
        w.writerows(rows)
    log = read_curves(path)
    # window 3 at the last iteration: (1 + 0 + 1) successes over (2 + 0 + 1) episodes
    assert pooled_success(log, 1, 3)[-1] == pytest.approx(2 / 3)
    assert np.isnan(pooled_success(log, 2, 3)).all()  # no stage-2 episodes at all
    out = plot_learning_curve(path, tmp_path / "curve.png", window=2)
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_dppo_update_moves_the_policy_toward_higher_reward(init_ckpt, tmp_path):
    """The whole objective (log-probs on the chain, GAE, advantage normalisation, denoising
    discount, clipped surrogate, Adam) on a bandit without the env: one decision per episode,
    reward = -distance of the executed actions to a fixed target. The deterministic chunk must
    move toward the target; with the reward's sign flipped it must move away."""
    from modex_policies.modex.finetune import Rollout
    from modex_policies.modex.policy import Condition

    def run(sign):
        cfg = tiny_cfg(
            n_envs=64,
            n_critic_warmup_itr=0,
            lr_warmup_iterations=0,
            actor_lr=1e-3,
            update_epochs=4,
            batch_size=128,
            ft_denoising_steps=5,
            iterations=1000,
            reward_scale_running=False,
            min_sampling_std=0.1,
            min_logprob_std=0.1,
        )
        tr = DPPOTrainer(
            cfg,
            init_ckpt,
            tmp_path / f"bandit{sign}",
            show_progress=False,
            env_kwargs={"point_cloud": False},
        )
        tr.env.close()
        a = tr.actor
        g = torch.Generator().manual_seed(0)
        cond_g = torch.randn(1, a.config.global_cond_dim, generator=g).expand(64, -1).contiguous()
        opp = torch.tensor([[1.0, 1.0, 0.0, 0.0]]).expand(64, -1).contiguous()
        cond = Condition(cond_g, opp)
        target = torch.full((a.config.n_action_steps, a.config.action_dim), 0.5)

        def det_dist():
            with torch.no_grad():
                x0 = a.sample_chain(
                    Condition(cond_g[:1], opp[:1]),
                    torch.Generator().manual_seed(1),
                    eta=0.0,
                    record=False,
                )
            return float((x0[0, : a.config.n_action_steps] - target).abs().mean())

        start = det_dist()
        for it in range(12):
            tr.iteration = it
            with torch.no_grad():
                chain = a.sample_chain(
                    cond,
                    torch.Generator().manual_seed(100 + it),
                    eta=1.0,
                    min_std=0.1,
                    noise_clip=3.0,
                    record=True,
                )
            x0 = chain.chunks[:, -1, : a.config.n_action_steps]
            reward = -sign * (x0 - target).abs().mean(dim=(1, 2)).numpy()
            ro = Rollout(
                obs={},
                cond=cond_g[None],
                opposition=opp[None],
                chains=chain.chunks[None],
                rewards=reward[None],
                valid=np.ones((1, 64), bool),
                dones=np.ones((1, 64), bool),
                success=np.zeros(64, bool),
                os_respected=np.zeros(64, bool),
                unstable=np.zeros(64, bool),
                stages=np.ones(64, int),
                returns=reward,
                env_steps=64,
                seconds=0.0,
                privileged=torch.zeros(64, 18),
            )
            tr.update(ro)
        return start, det_dist()

    start, toward = run(+1.0)
    _, away = run(-1.0)
    assert toward < start - 0.02, (start, toward)
    assert away > start + 0.02, (start, away)


def test_bc_regulariser_scores_the_pretrained_policys_chains(init_ckpt, tmp_path):
    cfg = tiny_cfg(bc_loss_coeff=0.1, n_critic_warmup_itr=0, iterations=1)
    tr = DPPOTrainer(
        cfg, init_ckpt, tmp_path / "bc", show_progress=False, env_kwargs={"point_cloud": False}
    )
    try:
        ro = tr.rollout()
        base = tr._base_chains(ro)
        assert base.shape == ro.chains.flatten(0, 1).shape
        assert not torch.equal(base, ro.chains.flatten(0, 1))  # its own draws
        upd = tr.update(ro)
        assert np.isfinite(upd["bc_loss"])
        assert all(not p.requires_grad for p in tr.base_actor.parameters())
        # its own copy of the init weights, which the actor's updates leave alone
        init = load_policy(init_ckpt).state_dict()
        base = tr.base_actor.state_dict()
        assert all(torch.equal(base[k], v) for k, v in init.items())
        assert any(not torch.equal(v, base[k]) for k, v in tr.actor.state_dict().items())
    finally:
        tr.close()


def test_trailing_mean_does_not_pad_with_zeros():
    from modex_policies.modex.curves import trailing_mean

    np.testing.assert_allclose(trailing_mean(np.array([2.0, 4.0, 6.0, 8.0]), 2), [2, 3, 5, 7])


def test_critic_with_its_own_encoder_trains(init_ckpt, tmp_path):
    tr = DPPOTrainer(
        tiny_cfg(critic_input="own", n_critic_warmup_itr=1),
        init_ckpt,
        tmp_path / "own",
        show_progress=False,
        env_kwargs={"point_cloud": False},
    )
    try:
        before = [p.detach().clone() for p in tr.critic.point_encoder.parameters()]
        upd = tr.update(tr.rollout())
        assert np.isfinite(upd["value_loss"])
        assert any(
            not torch.equal(a, b)
            for a, b in zip(before, tr.critic.point_encoder.parameters(), strict=False)
        )
    finally:
        tr.close()


def test_paired_rollouts_replay_a_runs_starts_and_perturb_moves_every_parameter(
    init_ckpt, tmp_path
):
    """benchmarks.compare.rollouts: the base policy rolled out at iteration 0 reproduces the
    run's own (critic-only) iteration 0 exactly; a sign perturbation moves every fine-tuned
    parameter by exactly eps and changes the rollout."""
    from benchmarks.compare.rollouts import compare_log_with_rollouts as compare
    from benchmarks.compare.rollouts import paired_rollouts, perturb_

    kwargs = {"point_cloud": False}
    # the test profile's first iteration trains only the critic
    finetune_tiny(tiny_cfg(iterations=1), init_ckpt, tmp_path / "run")
    base = paired_rollouts(init_ckpt, range(0, 1), profile="test", env_kwargs=kwargs)
    row = (tmp_path / "run" / "log.csv").read_text().splitlines()
    head, first = row[0].split(","), row[1].split(",")
    assert np.mean(base[0]["returns"]) == pytest.approx(float(first[head.index("return_mean")]))
    assert paired_rollouts(init_ckpt, range(0, 1), profile="test", env_kwargs=kwargs) == base
    moved = paired_rollouts(init_ckpt, range(0, 1), profile="test", env_kwargs=kwargs, perturb=0.05)
    assert moved[0]["stages"] == base[0]["stages"] and moved[0]["returns"] != base[0]["returns"]
    params = [torch.zeros(3, 2, requires_grad=True), torch.ones(4, requires_grad=True)]
    perturb_(params, 0.01)
    assert torch.allclose(params[0].abs(), torch.full((3, 2), 0.01))
    assert torch.allclose((params[1] - 1).abs(), torch.full((4,), 0.01))
    (tmp_path / "base.json").write_text(__import__("json").dumps(base))
    assert "(2 paired episodes)" in compare(tmp_path / "run" / "log.csv", tmp_path / "base.json")


def test_a_state_missing_a_trainable_tensor_is_refused_on_resume_and_export(init_ckpt, tmp_path):
    """A state that lacks one of the run's trainable tensors would keep that tensor's --init
    weights without a word: refused."""
    from modex_policies.core.checkpoint import CheckpointError
    from modex_policies.core.state_io import save_state

    run = tmp_path / "run"
    finetune_tiny(tiny_cfg(iterations=1), init_ckpt, run)
    state = load_state(run / STATE_FILE)
    dropped = sorted(state["extra"]["actor_trainable"])[0]
    del state["extra"]["actor_trainable"][dropped]
    save_state(state, run / STATE_FILE)
    with pytest.raises(CheckpointError, match="missing"):
        DPPOTrainer(tiny_cfg(iterations=2), init_ckpt, run, resume=True, show_progress=False,
                    env_kwargs={"point_cloud": False})  # fmt: skip
    # --export rebuilds the policy from the same state: refused alike, no file written
    with pytest.raises(CheckpointError, match="missing"):
        export_policy(run, init_ckpt, tmp_path / "exported.safetensors")
    assert not (tmp_path / "exported.safetensors").exists()
