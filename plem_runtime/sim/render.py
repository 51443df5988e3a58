"""Camera images of the MuJoCo model (the camera component's renderer, off the RT loop).

:class:`CameraRenderer` loads the launch folder's model (the file the RT driver steps), puts
a simulated state into it (``qpos``, then ``mj_forward``) and renders any of its cameras with
``mujoco.Renderer`` into a uint8 HxWx3 array.

The OpenGL platform (``MUJOCO_GL``) is chosen once per process, before mujoco is imported
(mujoco reads it at import): :func:`choose_gl` keeps a ``MUJOCO_GL`` the user set, else tries
EGL, then OSMesa, each in a short child process that renders one frame (a platform whose
library is missing or whose display cannot be opened fails there, not in the component).
EGL needs no GPU: Mesa's EGL renders on the CPU (llvmpipe) where there is none, which is what
this project's 2-core CI machine does; OSMesa is the fallback where no EGL library is
installed. Mesa's software rasteriser gets one thread (``LP_NUM_THREADS=1`` unless set), so
a frame costs at most one core.

The shadow map is what a software frame costs most. On the CI machine (2 cores, llvmpipe),
per 224x224 frame: MuJoCo's default 4096 px map 185 ms, a 512 px map 30 ms, no shadows 10 ms
(idle; three times as much with the machine busy: tests/benchmarks/bench_camera.py). So the
camera renders without shadows by default (:data:`SHADOW_SIZE` 0): a camera at 10 Hz then
takes a tenth of a core, not a third; ``shadow_size: 512`` (a camera parameter) turns them
on, for a policy trained on images with shadows.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
from typing import Sequence

import numpy as np

from plem_runtime.errors import PlemError
from plem_runtime.sim.physics_model import mujoco_module

log = logging.getLogger("plem.sim.render")
logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL's INFO line at import

#: The OpenGL platforms tried, in order, when MUJOCO_GL is not set.
PLATFORMS = ("egl", "osmesa")
#: px: the shadow map's side (MuJoCo's default is 4096); 0: no shadows (the default).
SHADOW_SIZE = 0
#: s a platform's probe (a fresh Python importing mujoco and rendering a frame) may take
PROBE_TIMEOUT = 60.0
#: The Debian packages each platform needs (what .ci/run installs).
DEBIAN_PACKAGES = "libegl1 libegl-mesa0 libgl1 libopengl0 libgl1-mesa-dri libosmesa6"

_PROBE = """
import mujoco
from OpenGL import GL
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><light pos="0 0 1"/>'
                                   '<geom type="sphere" size=".1"/></worldbody></mujoco>')
r = mujoco.Renderer(m, 8, 8)
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r.update_scene(d)
r.render()
print((GL.glGetString(GL.GL_RENDERER) or b"?").decode(errors="replace"))
r.close()
"""


def render_error(why: str) -> PlemError:
    return PlemError(
        "No OpenGL platform for MuJoCo's renderer",
        what="EGL or OSMesa, which mujoco.Renderer renders the cameras with (no display or "
             "GPU needed)",
        why=why,
        how=f"Install the system libraries (Debian/Ubuntu: apt-get install {DEBIAN_PACKAGES}), "
            "or set MUJOCO_GL to a platform that works here; or run without cameras")


def probe(platform: str) -> tuple[bool, str]:
    """Whether MuJoCo renders a frame with ``platform`` here, and the OpenGL renderer's
    name (or why not), from a child process: the platform is fixed at import."""
    env = {**os.environ, "MUJOCO_GL": platform, "PYOPENGL_PLATFORM": platform}
    env.setdefault("LP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory(prefix="plem_gl_") as cwd:  # any MUJOCO_LOG.TXT there
        try:
            done = subprocess.run([sys.executable, "-c", _PROBE], env=env, cwd=cwd,
                                  capture_output=True, text=True, timeout=PROBE_TIMEOUT)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return False, f"{type(exc).__name__}: {exc}"
    if done.returncode != 0:
        lines = [ln for ln in done.stderr.strip().splitlines() if ln.strip()]
        return False, lines[-1] if lines else f"exit code {done.returncode}"
    return True, done.stdout.strip().splitlines()[-1] if done.stdout.strip() else "?"


def choose_gl() -> tuple[str, str]:
    """The OpenGL platform this process renders with, and why; sets ``MUJOCO_GL`` (and
    PyOpenGL's platform) for the mujoco import that follows."""
    if "mujoco" in sys.modules:  # imported already: its platform is fixed
        from mujoco.rendering.classic import gl_context

        return gl_context._MUJOCO_GL or "glfw", "mujoco was imported before the choice"
    os.environ.setdefault("LP_NUM_THREADS", "1")
    given = os.environ.get("MUJOCO_GL", "").strip().lower()
    if given:
        os.environ.setdefault("PYOPENGL_PLATFORM", given)
        return given, "MUJOCO_GL is set"
    failed = []
    for platform in PLATFORMS:
        ok, detail = probe(platform)
        if ok:
            os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = platform
            software = " (software, on the CPU)" if "llvmpipe" in detail or \
                "softpipe" in detail else ""
            return platform, f"OpenGL renderer {detail}{software}" + (
                f"; {'; '.join(failed)}" if failed else "")
        failed.append(f"{platform}: {detail}")
    raise render_error("; ".join(failed))


class CameraRenderer:
    """Renders cameras of the model at ``path``, ``width`` x ``height``, in the thread that
    made it (an OpenGL context is current in one thread)."""

    def __init__(self, path: str, cameras: Sequence[str], width: int, height: int, *,
                 shadow_size: int = SHADOW_SIZE) -> None:
        mujoco = self.mujoco = mujoco_module()
        # MuJoCo's warnings into the log, not into a MUJOCO_LOG.TXT in the working folder
        mujoco.set_mju_user_warning(lambda text: log.warning("MuJoCo: %s", text.strip()))
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except Exception as exc:
            raise PlemError(f"Cannot load the MuJoCo model {path}",
                            what="The launch folder's sim_model.xml (written by plem-launch "
                                 "simulator:=mujoco)", why=str(exc),
                            how="Re-run plem-launch with simulator:=mujoco") from None
        model = self.model
        names = [model.camera(i).name for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in names]
        if unknown:
            raise PlemError(f"No camera '{unknown[0]}' in the MuJoCo model",
                            what=f"cameras naming the model's cameras: {', '.join(names)}",
                            why=f"{path} has no camera "
                                f"{', '.join(repr(u) for u in unknown)}",
                            how="Name one of those, add a <camera> to the scene, or mount "
                                "one on a link (the camera's mounts parameter)")
        self.cameras = list(cameras)
        self.width, self.height = int(width), int(height)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        if shadow_size > 0:
            model.vis.quality.shadowsize = int(shadow_size)
        self.data = mujoco.MjData(model)
        mujoco.mj_forward(model, self.data)
        try:
            self.renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as exc:  # no context: the platform chosen cannot render here
            raise render_error(f"{type(exc).__name__}: {exc}") from None
        if shadow_size <= 0:
            self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def set_state(self, qpos: Sequence[float]) -> None:
        """The simulated state to render: the whole position vector, then mj_forward."""
        if len(qpos) != self.model.nq:
            raise ValueError(f"a state of {len(qpos)} positions for a model of nq "
                             f"{self.model.nq}")
        self.data.qpos[:] = qpos
        self.mujoco.mj_forward(self.model, self.data)

    def render(self, camera: str) -> np.ndarray:
        """``camera``'s image of the state set last: uint8, height x width x 3."""
        self.renderer.update_scene(self.data, camera)
        return self.renderer.render()

    def close(self) -> None:
        renderer, self.renderer = getattr(self, "renderer", None), None
        if renderer is not None:
            renderer.close()
