"""benchmarks/speed: the command lines keep their flags, and the env benchmark's ratio is the
env time over the floor measured in the same run."""

import pytest

from benchmarks.speed import collect_speed, env_speed, finetune_speed, policy_speed, vector_speed


def test_flags_parse_into_the_configs():
    cfg = env_speed.tyro.cli(
        env_speed.Config, args=["--controllers", "osc_plugin", "--stages", "1", "3"]
    )
    assert cfg.controllers == ("osc_plugin",) and cfg.stages == (1, 3) and cfg.episodes == 2
    with pytest.raises(SystemExit):
        env_speed.tyro.cli(env_speed.Config, args=["--controllers", "torque"])
    cfg = vector_speed.tyro.cli(vector_speed.Config, args=["--async-envs", "2", "--steps", "50"])
    assert cfg.async_envs == (2,) and cfg.native_envs == (2, 8, 32) and cfg.steps == 50
    cfg = policy_speed.tyro.cli(policy_speed.Config, args=["--train-steps", "3"])
    assert cfg.train_steps == 3 and cfg.profile == "cpu"
    cfg = finetune_speed.tyro.cli(finetune_speed.Config, args=["--iterations", "1"])
    assert cfg.iterations == 1 and cfg.init.name == "modex_bc_cpu.safetensors"
    cfg = collect_speed.tyro.cli(collect_speed.Config, args=["--success-rates", "1", ".5", ".25"])
    assert cfg.success_rates == (1.0, 0.5, 0.25)
    assert collect_speed.tyro.cli(collect_speed.Config, args=[]).success_rates is None


def test_env_speed_prints_the_ratio_to_the_floor_of_the_same_run(capsys, monkeypatch):
    rows, real = [], env_speed.measure

    def measure(*args):
        row = real(*args)
        rows.append(row)
        return row

    monkeypatch.setattr(env_speed, "measure", measure)
    env_speed.main(["--controllers", "osc_plugin", "--stages", "1", "--policies", "random",
                    "--episodes", "1"])  # fmt: skip
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and len(rows) == 2  # header, cloud off, cloud on
    for line, row, cloud in zip(lines[1:], rows, (False, True), strict=True):
        floor = row["cloud_floor_ms"] if cloud else row["physics_ms"]
        assert float(line.split()[-3]) == pytest.approx(row["env_ms"] / floor, abs=0.006)
        assert row["steps"] == 110 and row["env_ms"] > 0
