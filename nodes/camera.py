"""The camera process: the simulated cameras' images, on the sensor keys.

    python -m nodes.camera --plan /tmp/wim_launch_<ts>/plan.json

Under ``simulator:=mujoco`` (plem-launch refuses the camera without it) it loads the launch
folder's ``sim_model.xml``, the model the RT driver steps (the driver's
``backend_params.model`` in the plan), so that the two agree on the state vector. It
subscribes to the driver's simulated state (``plem/<robot>/rt_driver/sim/state``, the arm and
the scene's objects) and, ``rate`` times a second, puts the latest state into its copy of the
model (qpos, ``mj_forward``) and renders each camera of ``cameras`` at ``size`` with
MuJoCo's renderer (plem_runtime.sim.render: EGL, or OSMesa without EGL; the log says which).
Each frame goes out on ``plem/<robot>/sensors/<camera>`` as a SensorSample (uint8, HxWx3),
stamped with the state's stamp: the wall time of the simulated moment it shows, which is what
the AI server's staleness check reads. No new state since the last frame (the driver is
gone): no frame, so a policy waiting on the camera sees it stale.

The renderer is a process of its own, never in the RT loop: software rendering takes tens of
ms a frame. It renders on one thread (Mesa's rasteriser too), and off the loop's CPU when the
RT driver is pinned to one (its ``cpu`` parameter).
"""

from __future__ import annotations

import os
import sys
import threading
import time

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.errors import ComponentError
from plem_runtime.launch.node_runtime import NodeContext, run_node
from plem_runtime.launch.node_scope import NodeScope
from plem_runtime.plan import load_config

NAME = "camera"
#: s between two "cannot keep up" warnings
WARN_EVERY = 30.0


class Params(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    cameras: list[str] = msgspec.field(default_factory=lambda: ["scene"])  # to render
    rate: float = 10.0  # Hz: frames a second of each camera
    size: str = "224x224"  # width x height, pixels (openpi's input size)
    #: cameras fixed to links, {wrist: {link: tool0, pos: [...]}}: plem-launch puts them in
    #: the model (resolve's _mounts); here only so that the parameter is known
    mounts: dict[str, dict] = {}
    #: px of the shadow map: 0, none (a third of the cost: plem_runtime.sim.render); 512
    #: for shadows (MuJoCo's own map is 4096 px, 20 times the cost)
    shadow_size: int = 0

    def check(self) -> None:
        if not self.cameras:
            raise ValueError("cameras is empty: name at least one (scene is the default)")
        if not 0 < self.rate <= 1000:  # NaN too
            raise ValueError(f"rate is {self.rate}: frames a second, above 0 and at most 1000")
        self.dimensions()
        if self.shadow_size < 0:
            raise ValueError(f"shadow_size is {self.shadow_size}: pixels, 0 for no shadows")

    def dimensions(self) -> tuple[int, int]:
        w, sep, h = self.size.lower().partition("x")
        if not (sep and w.isdigit() and h.isdigit() and 0 < int(w) <= 4096 and
                0 < int(h) <= 4096):
            raise ValueError(f"size is '{self.size}': <width>x<height> in pixels, such as "
                             "224x224")
        return int(w), int(h)


def model_path(ctx: NodeContext) -> str:
    """The RT driver's MuJoCo model, as the plan names it."""
    drv = ctx.plan.components.get("rt_driver")
    params = dict(drv.params) if drv is not None else {}
    path = params.get("backend_params", {}).get("model") if \
        params.get("backend") == "mujoco" else None
    if not path:
        raise ComponentError("The camera has no model to render",
                             what="The RT driver's MuJoCo model (backend mujoco, "
                                  "backend_params.model in the plan)",
                             why="This plan's RT driver is not simulated in MuJoCo",
                             how="Launch with simulator:=mujoco")
    return str(path)


def off_the_loop_cpu(ctx: NodeContext) -> str:
    """Keep off the CPU the RT driver's loop is pinned to (when it is pinned)."""
    drv = ctx.plan.components.get("rt_driver")
    cpu = drv.params.get("cpu") if drv is not None else None
    if not isinstance(cpu, int) or not hasattr(os, "sched_setaffinity"):
        return "any CPU (the RT loop is not pinned)"
    others = os.sched_getaffinity(0) - {cpu}
    if not others:
        return f"CPU {cpu} (the RT loop's: no other)"
    os.sched_setaffinity(0, others)
    return f"CPUs {', '.join(map(str, sorted(others)))} (off the RT loop's CPU {cpu})"


class Frames:
    """The latest simulated state, and the frames rendered from it at the rate."""

    def __init__(self, bus: Bus, renderer, cameras: list[str], log) -> None:
        self.renderer, self.cameras, self.log = renderer, cameras, log
        self.latest: m.SimState | None = None
        self.shown: m.SimState | None = None
        self.publishers = {c: bus.publisher(keys.SENSOR, name=c) for c in cameras}
        self.frames = 0
        self.cost_s = 0.0  # of the last round, every camera
        self._warned = -WARN_EVERY

    def on_state(self, msg: m.SimState) -> None:
        self.latest = msg

    def tick(self, period: float) -> None:
        state = self.latest
        if state is None or state is self.shown:
            return
        if state.nq != self.renderer.nq or len(state.qpos) != self.renderer.nq:
            raise ComponentError(
                "The simulated state does not fit the camera's model",
                what="The RT driver's state of the model the camera loaded (the same "
                     "sim_model.xml)",
                why=f"The state has nq {state.nq} ({len(state.qpos)} positions), the model "
                    f"{self.renderer.nq}",
                how="Restart the launch (plem-launch writes one model for both); a driver "
                    "of another launch may publish on this robot's name")
        self.shown = state
        t0 = time.perf_counter()
        self.renderer.set_state(state.qpos)
        for camera in self.cameras:
            img = self.renderer.render(camera)
            self.publishers[camera].put(m.encode(m.SensorSample(
                stamp=state.stamp, data=m.Array(dtype=img.dtype.str, shape=list(img.shape),
                                                data=img.tobytes())), m.MSGPACK))
        self.cost_s = time.perf_counter() - t0
        self.frames += 1
        if self.frames == 1:
            self.log.info("first frames rendered in %.0f ms (%d camera(s))",
                          self.cost_s * 1e3, len(self.cameras))
        elif self.cost_s > period and time.monotonic() - self._warned > WARN_EVERY:
            self._warned = time.monotonic()
            self.log.warning("rendering %d camera(s) takes %.0f ms, more than the %.0f ms "
                             "between frames: frames come slower than the rate",
                             len(self.cameras), self.cost_s * 1e3, period * 1e3)


def run(stop: threading.Event, frames: Frames, period: float) -> None:
    """Render on this thread (the OpenGL context's) every period until stop; a late round
    starts the grid again from now rather than catching up in a burst."""
    deadline = time.monotonic()
    while not stop.is_set():
        deadline += period
        delay = deadline - time.monotonic()
        if delay > 0:
            if stop.wait(delay):
                return
        else:
            deadline = time.monotonic()
        frames.tick(period)


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    params = load_config(Params, ctx.params, where=NAME)
    width, height = params.dimensions()
    path = model_path(ctx)
    cpus = off_the_loop_cpu(ctx)
    from plem_runtime.sim.render import CameraRenderer, choose_gl

    platform, why = choose_gl()  # before mujoco is imported: it reads MUJOCO_GL then
    renderer = CameraRenderer(path, params.cameras, width, height,
                              shadow_size=params.shadow_size)
    try:
        with Bus.for_plan(plan, NAME) as bus, NodeScope(bus, log) as scope:
            frames = Frames(bus, renderer, params.cameras, log)
            scope.subscribe(keys.SIM_STATE, frames.on_state)
            scope.token(keys.ALIVE, component=NAME)
            log.info("camera(s) %s at %s, %g Hz, rendered with MUJOCO_GL=%s (%s), shadows %s, "
                     "on %s", ", ".join(params.cameras), f"{width}x{height}", params.rate,
                     platform, why, f"{params.shadow_size} px" if params.shadow_size else
                     "off", cpus)
            run(ctx.stop, frames, 1.0 / params.rate)
            log.info("camera stopped after %d rounds of frames", frames.frames)
    finally:
        renderer.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
