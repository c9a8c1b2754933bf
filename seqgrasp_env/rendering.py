"""Rendering of SeqGrasp: MuJoCo's offscreen renderer and its passive viewer, with the image
size checked before MuJoCo sees it."""

from __future__ import annotations

import os

import mujoco

from seqgrasp_env.display import display_available
from seqgrasp_env.validation import check_int

RENDER_MODES = ("human", "rgb_array", "depth_array")


def check_render_mode(render_mode: str | None) -> None:
    """``None`` or one of :data:`RENDER_MODES`; ``"human"`` only with a display."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode {render_mode!r} not in {list(RENDER_MODES)}")
    if render_mode == "human" and not display_available():
        raise RuntimeError(
            "render_mode='human' opens MuJoCo's viewer, which needs a display, and none is "
            "available (DISPLAY/WAYLAND_DISPLAY unset); use render_mode='rgb_array' to get "
            "frames offscreen"
        )


def check_render_size(width, height, model: mujoco.MjModel | None = None) -> tuple[int, int]:
    """Image width and height: ints >= 1 and, given the model, within its offscreen buffer."""
    width, height = check_int(width, "render width", 1), check_int(height, "render height", 1)
    if model is not None:
        buf_w, buf_h = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if width > buf_w or height > buf_h:
            raise ValueError(
                f"render size {width}x{height} exceeds the model's offscreen buffer "
                f"{buf_w}x{buf_h}; raise it with scene_config=SceneConfig(render_width="
                f"{max(width, buf_w)}, render_height={max(height, buf_h)}) "
                "(seqgrasp_env.models.scene.SceneConfig), or render a smaller image"
            )
    return width, height


def offscreen_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` with shadows and reflections off (they cost ~8x on a CPU renderer),
    or a clear error when no OpenGL context can be made (no display, MUJOCO_GL not set before
    mujoco was imported)."""
    width, height = check_render_size(width, height, model)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as e:  # GLFW/EGL/OSMesa raise their own error types
        raise RuntimeError(
            f"offscreen rendering failed ({type(e).__name__}: {e}); MUJOCO_GL is "
            f"{os.environ.get('MUJOCO_GL')!r}. Without a display set MUJOCO_GL=egl (or osmesa) "
            "before mujoco is first imported; `import seqgrasp_env` does this itself when it "
            "is imported first"
        ) from e
    flags = renderer.scene.flags
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return renderer


class SceneRenderer:
    """What ``SeqGraspEnv.render`` draws with: an offscreen renderer made at the first frame,
    or MuJoCo's passive viewer for ``"human"``."""

    def __init__(self, render_mode: str | None, width: int, height: int, camera: str):
        self.render_mode, self.width, self.height, self.camera = render_mode, width, height, camera
        self._renderer: mujoco.Renderer | None = None
        self._viewer = None

    def render(self, model: mujoco.MjModel, data: mujoco.MjData):
        if self.render_mode == "human":
            if self._viewer is None:
                # Imported here: the viewer pulls in GLFW, which only "human" rendering needs.
                import mujoco.viewer

                self._viewer = mujoco.viewer.launch_passive(model, data)
            self._viewer.sync()
            return None
        if self._renderer is None:
            self._renderer = offscreen_renderer(model, self.height, self.width)
        r = self._renderer
        if self.render_mode == "depth_array":
            r.enable_depth_rendering()
        else:
            r.disable_depth_rendering()
        r.update_scene(data, camera=self.camera)
        return r.render().copy()

    def __getstate__(self) -> dict:
        """Pickle / ``copy.deepcopy`` state (an env's copy): everything but the renderer and the
        viewer (an OpenGL context and a window do not copy); the copy opens them again on its
        first ``render``."""
        return {**self.__dict__, "_renderer": None, "_viewer": None}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
