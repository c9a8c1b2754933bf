"""Native MuJoCo plugins of SeqGrasp, compiled on demand.

``osc_plugin.c`` is the Panda's operational-space controller (the law of
:class:`seqgrasp_env.controller.OperationalSpaceController`) as the MuJoCo actuator plugin
``seqgrasp.osc``: with it a control step is one ``mujoco.mj_step(m, d, nstep)``.

The shared library is built with the system C compiler (``$CC``, else ``cc``, else ``gcc``)
against the headers and ``libmujoco.so.<version>`` shipped in the ``mujoco`` wheel (rpath to
the wheel's folder), into a per-user cache folder (``$SEQGRASP_NATIVE_CACHE``, else
``$XDG_CACHE_HOME/seqgrasp/native``, else ``~/.cache/seqgrasp/native``). The file name
carries a hash of the source, the compiler command, the flags, the platform and the mujoco
version, so a changed source or mujoco upgrade builds a new file and a cached one is reused
as is. The build writes a temporary file and renames it into place (atomic), so processes that
race on a cold cache never load half a library. There is no fallback: a missing compiler or a
failed build raises :class:`RuntimeError` with the command and the compiler's output.

Every copy of an ``mjData`` (``mj_copyData``, ``copy``/``deepcopy``/pickle of a ``mujoco.MjData``)
gets its own configuration of the plugin and steps as the original: the plugin keeps it in a
table keyed by the ``mjData``, not behind ``plugin_data`` (``osc_plugin.c`` says why). A pickled
model names the plugin by slot: :func:`osc_plugin_slot`.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import mujoco
import numpy as np

#: Name under which ``osc_plugin.c`` registers itself.
OSC_PLUGIN_NAME = "seqgrasp.osc"
#: Config attributes of ``seqgrasp.osc`` (the order of ``kAttributes`` in the C file).
OSC_PLUGIN_ATTRIBUTES = (
    "site",
    "kp_pos",
    "kp_ori",
    "damping_ratio",
    "kp_null",
    "max_pos_error",
    "max_ori_error",
    "rest",
    "torque_limit",
)
OSC_SOURCE = Path(__file__).with_name("osc_plugin.c")
#: No -march=native: the cache may be shared by machines with different CPUs. No -ffast-math:
#: the law should round like the Python controller's (checked by tests/test_osc_plugin.py).
CFLAGS = (
    "-O2",
    "-fPIC",
    "-shared",
    "-std=c11",
    "-pthread",
    "-Wall",
    "-Wextra",
    "-Wno-unused-parameter",
)

_lock = threading.Lock()
_loaded: dict[str, Path] = {}  # plugin name -> library loaded into this process


def mujoco_dirs() -> tuple[Path, Path]:
    """(include folder, libmujoco.so file) of the installed mujoco wheel."""
    root = Path(mujoco.__file__).parent
    include = root / "include"
    lib = root / f"libmujoco.so.{mujoco.__version__}"
    if not lib.exists():  # unusual wheel layout: any libmujoco.so* next to the package
        found = sorted(root.glob("libmujoco.so*"))
        if not found:
            raise RuntimeError(f"no libmujoco.so* in {root}: cannot build native plugins")
        lib = found[-1]
    if not (include / "mujoco" / "mujoco.h").exists():
        raise RuntimeError(f"no mujoco/mujoco.h under {include}: cannot build native plugins")
    return include, lib


def cache_dir() -> Path:
    env = os.environ.get("SEQGRASP_NATIVE_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "seqgrasp" / "native"


def compiler_command() -> list[str]:
    """The C compiler command: ``$CC`` (may hold arguments), else ``cc``, else ``gcc``."""
    cc = os.environ.get("CC")
    if cc:
        return shlex.split(cc)
    for name in ("cc", "gcc"):
        if shutil.which(name):
            return [name]
    return ["cc"]  # not found: building says so with this name


def _build_key(source: bytes, compiler: list[str], lib: Path) -> str:
    h = hashlib.sha256()
    for part in (
        source,
        " ".join(compiler).encode(),
        " ".join(CFLAGS).encode(),
        mujoco.__version__.encode(),
        str(lib).encode(),
        platform.machine().encode(),
        sys.platform.encode(),
    ):
        h.update(part)
        h.update(b"\0")
    return h.hexdigest()[:20]


def library_path(source: Path = OSC_SOURCE, cache: Path | None = None) -> Path:
    """Where :func:`build` puts (or finds) the library of ``source``."""
    _, lib = mujoco_dirs()
    key = _build_key(Path(source).read_bytes(), compiler_command(), lib)
    return Path(cache or cache_dir()) / f"lib{Path(source).stem}-{key}.so"


def build(source: Path = OSC_SOURCE, cache: Path | None = None) -> Path:
    """Compile ``source`` into the cache unless it is there already; returns the library path.

    Raises RuntimeError (with the command and the compiler's stderr) if it cannot be built.
    """
    source = Path(source)
    out = library_path(source, cache)
    if out.exists():
        return out
    include, lib = mujoco_dirs()
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
    os.close(fd)
    cmd = [
        *compiler_command(),
        *CFLAGS,
        f"-I{include}",
        str(source),
        "-o",
        tmp,
        str(lib),
        f"-Wl,-rpath,{lib.parent}",
        "-lm",
    ]
    try:
        try:
            res = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as e:  # no such compiler, not executable, ...
            raise RuntimeError(
                f"cannot build the native plugin {source.name}: the C compiler could not be "
                f"run ({e}).\ncommand: {shlex.join(cmd)}\nInstall a C compiler (cc/gcc) or "
                "point $CC at one."
            ) from e
        if res.returncode != 0:
            raise RuntimeError(
                f"building the native plugin {source.name} failed (exit {res.returncode}).\n"
                f"command: {shlex.join(cmd)}\nstderr:\n{res.stderr.strip()}"
            )
        os.replace(tmp, out)  # atomic: a racing process sees the whole file or none
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def load_osc_plugin() -> Path:
    """Build (if needed) and load ``seqgrasp.osc`` into this process, once; returns the path."""
    with _lock:
        if OSC_PLUGIN_NAME in _loaded:
            return _loaded[OSC_PLUGIN_NAME]
        path = build(OSC_SOURCE)
        mujoco.mj_loadPluginLibrary(str(path))
        _loaded[OSC_PLUGIN_NAME] = path
        return path


@functools.cache
def osc_plugin_slot() -> int:
    """The slot at which ``seqgrasp.osc`` is registered in this process (loading it if needed).

    A compiled (and a pickled) ``mjModel`` names its plugins by slot, the order in which plugin
    libraries registered, so a model pickled in one process runs this plugin in another only
    where it registered at the same slot.
    """
    path = load_osc_plugin()
    # The same path dlopen()ed again returns the handle MuJoCo already holds: no second
    # registration.
    return int(ctypes.CDLL(str(path)).seqgrasp_osc_slot())


def plugin_config(
    model: mujoco.MjModel, instance: int, attributes: tuple[str, ...] = OSC_PLUGIN_ATTRIBUTES
) -> dict[str, str]:
    """The config attributes of a compiled plugin instance (``mjModel.plugin_attr``), as the
    plugin declared them (``attributes``, in declaration order)."""
    start = int(model.plugin_attradr[instance])
    raw = bytes(model.plugin_attr.astype(np.uint8)[start:])
    values = raw.split(b"\0")[: len(attributes)]
    return {k: v.decode() for k, v in zip(attributes, values, strict=False)}
