"""A command that renders picks the offscreen GL before MuJoCo is imported: MuJoCo reads
MUJOCO_GL once, at its import, so an entry module whose first imports load mujoco before
seqgrasp_env would render nothing on a machine without a display (`benchmarks.sequence_video`
did, after its imports were sorted)."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import importlib, importlib.abc, os, sys
seen = []
class FirstMujoco(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "mujoco" and not seen:
            seen.append(os.environ.get("MUJOCO_GL"))
        return None
sys.meta_path.insert(0, FirstMujoco())
importlib.import_module(sys.argv[1])
print(seen[0] if seen else "not imported")
"""


def entry_modules_importing_mujoco() -> list[str]:
    """Runnable modules (``if __name__ == "__main__"``) outside the env with a top-level
    ``import mujoco``."""
    found = []
    for pkg in ("modex_policies", "baselines", "benchmarks"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            src = path.read_text()
            if '__name__ == "__main__"' not in src:
                continue
            tree = ast.parse(src)
            if any(
                isinstance(n, ast.Import) and any(a.name == "mujoco" for a in n.names)
                for n in tree.body
            ):
                found.append(".".join(path.relative_to(ROOT).with_suffix("").parts))
    return found


def test_the_scan_finds_the_rendering_commands():
    assert "benchmarks.sequence_video" in entry_modules_importing_mujoco()


@pytest.mark.parametrize("module", entry_modules_importing_mujoco())
def test_mujoco_is_imported_after_the_gl_choice(module):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run(
        [sys.executable, "-c", PROBE, module], cwd=ROOT, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() in ("egl", "osmesa"), (
        f"{module} imports mujoco before seqgrasp_env (MUJOCO_GL was {out.stdout.strip()!r})"
    )
