import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402

import seqgrasp_env  # noqa: E402,F401  (registers SeqGrasp-v0)


@pytest.fixture
def env():
    e = gym.make("SeqGrasp-v0")
    yield e
    e.close()
