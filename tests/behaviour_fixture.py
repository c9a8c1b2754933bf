"""The behaviour fixture: outputs of a fixed set of runs that a refactor must leave unchanged.

The runs, each through its user-facing command from fixed seeds:

* evaluations of the shipped MoDex-BC file and of the expert, protocols ``feasible`` and ``all``,
  the quick profile's trials (2 per OS and stage, evaluation seed 0): ``episodes.csv``,
  ``metrics.json``, ``provenance.json``;
* a short BC run (test profile, synthetic episodes, 20 steps) and a short DPPO run (test profile,
  2 iterations, from a tiny MoDex-BC file built from seed 0): ``log.csv`` and the SHA-256 of every
  tensor of the policy each writes.

What is left out is what legitimately differs between two runs of the same code: wall-clock
columns (``*_s``, ``*_per_s``), ``bank_path`` (where the package is installed), the software
versions and CPU name in ``provenance.json``, and TensorBoard event files.

The recorded outputs depend on floating-point results of torch and MuJoCo kernels, which can
differ between CPU instruction sets; :func:`numerics_fingerprint` digests a few such kernels on
code that is not the project's, so a test can tell "this machine computes differently" (the
fixture does not apply; regenerate it) from "the project's behaviour changed" (a failure).

Regenerate (only on purpose, saying in the commit what changed and why)::

    python tests/behaviour_fixture.py --write
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "behaviour"
SHIPPED_BC = ROOT / "checkpoints" / "modex_bc_cpu.safetensors"

#: (name, selector flags, protocol) of the four evaluations.
EVALUATIONS = (
    ("modex-bc_feasible", ("--checkpoint", str(SHIPPED_BC)), "feasible"),
    ("modex-bc_all", ("--checkpoint", str(SHIPPED_BC)), "all"),
    ("expert_feasible", ("--method", "expert"), "feasible"),
    ("expert_all", ("--method", "expert"), "all"),
)
EVAL_FLAGS = ("--seeds", "0", "--trials", "2", "--workers", "2", "--no-progress")
BC_FLAGS = (
    "--profile", "test", "--synthetic", "--steps", "20", "--batch-size", "8",
    "--checkpoint-every", "10", "--log-every", "1", "--num-threads", "1", "--no-progress",
)  # fmt: skip
DPPO_FLAGS = ("--profile", "test", "--iterations", "2", "--no-progress")
PROVENANCE_DROPPED = ("bank_path", "software")


def is_wall_clock(name: str) -> bool:
    return name.endswith("_s") or name.endswith("_per_s")


def csv_without_wall_clock(path: Path) -> str:
    """The CSV's text with its wall-clock columns removed (column order and values kept)."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    keep = [i for i, name in enumerate(rows[0]) if not is_wall_clock(name)]
    out = io.StringIO(newline="")
    csv.writer(out, lineterminator="\n").writerows([[r[i] for i in keep] for r in rows])
    return out.getvalue()


def json_without(path: Path, dropped=(), wall_clock=True) -> str:
    data = json.loads(path.read_text())
    data = {
        k: v
        for k, v in data.items()
        if k not in dropped and not (wall_clock and is_wall_clock(k.rsplit("/", 1)[-1]))
    }
    return json.dumps(data, indent=1, sort_keys=True) + "\n"


def tensor_digests(path: Path) -> str:
    """One line per tensor of a safetensors file: name, dtype, shape, SHA-256 of its bytes."""
    import torch
    from safetensors import safe_open

    lines = []
    with safe_open(str(path), "pt") as f:
        for name in sorted(f.keys()):
            t = f.get_tensor(name).contiguous()
            digest = hashlib.sha256(t.view(-1).view(torch.uint8).numpy())
            lines.append(f"{name} {t.dtype} {tuple(t.shape)} {digest.hexdigest()[:16]}")
    return "\n".join(lines) + "\n"


def _run(module: str, *args: str) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=ROOT, env=env, capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{module} {' '.join(args)} exited {proc.returncode}:\n{proc.stderr}")


def _tiny_modex_bc(path: Path) -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import save_tiny_modex_bc

    return save_tiny_modex_bc(path)


def produce(work: Path) -> dict[str, str]:
    """Run every fixture command under ``work``; {file name: normalised text}."""
    out: dict[str, str] = {}
    for name, selector, protocol in EVALUATIONS:
        d = work / name
        _run("modex_policies.evaluate", *selector, "--protocol", protocol, *EVAL_FLAGS,
             "--out", str(d))  # fmt: skip
        out[f"{name}.episodes.csv"] = csv_without_wall_clock(d / "episodes.csv")
        out[f"{name}.metrics.json"] = json_without(d / "metrics.json")
        out[f"{name}.provenance.json"] = json_without(d / "provenance.json", PROVENANCE_DROPPED)
    bc = work / "bc"
    _run("modex_policies.train", *BC_FLAGS, "--out", str(bc))
    out["bc.log.csv"] = csv_without_wall_clock(bc / "log.csv")
    out["bc.policy.txt"] = tensor_digests(bc / "policy.safetensors")
    init = _tiny_modex_bc(work / "tiny_bc.safetensors")
    ft = work / "dppo"
    _run("modex_policies.finetune", "--init", str(init), *DPPO_FLAGS, "--out", str(ft))
    out["dppo.log.csv"] = csv_without_wall_clock(ft / "log.csv")
    out["dppo.policy.txt"] = tensor_digests(ft / "policy.safetensors")
    return out


FINGERPRINT_XML = """
<mujoco><option timestep="0.002"/><worldbody><geom type="plane" size="1 1 .1"/>
<body pos="0 0 .3"><freejoint/><geom type="box" size=".05 .04 .03" density="800"/></body>
<body pos=".02 0 .45"><freejoint/><geom type="capsule" size=".02 .05" density="500"/></body>
</worldbody></mujoco>
"""


def numerics_fingerprint() -> str:
    """Digest of torch and MuJoCo kernels of the kinds the fixture's runs use, on code and data
    that are not the project's: equal on two machines -> the fixture's numbers must be too."""
    import mujoco
    import numpy as np
    import torch

    g = torch.Generator().manual_seed(0)
    x = torch.randn(4, 32, 16, generator=g)
    net = torch.nn.Sequential(
        torch.nn.Conv1d(32, 64, 5, padding=2), torch.nn.GroupNorm(8, 64), torch.nn.Mish(),
        torch.nn.Flatten(), torch.nn.Linear(64 * 16, 32), torch.nn.LayerNorm(32),
    )  # fmt: skip
    torch.manual_seed(0)
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.1, generator=g)
    with torch.no_grad():
        y = net(x).max(dim=0).values.cumsum(0)
    model = mujoco.MjModel.from_xml_string(FINGERPRINT_XML)
    data = mujoco.MjData(model)
    for _ in range(300):
        mujoco.mj_step(model, data)
    h = hashlib.sha256(y.numpy().tobytes())
    h.update(np.asarray(data.qpos).tobytes())
    return h.hexdigest()[:16]


def write_golden() -> None:
    import tempfile

    GOLDEN.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        files = produce(Path(tmp))
    for name, text in files.items():
        (GOLDEN / name).write_text(text)
    (GOLDEN / "numerics_fingerprint.txt").write_text(numerics_fingerprint() + "\n")
    print(f"wrote {len(files)} files to {GOLDEN}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/behaviour_fixture.py --write")
    write_golden()
