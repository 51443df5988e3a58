"""The AI server process: hosts learned policies and runs one on the robot, safety-filtered.

    python -m nodes.ai_server --plan /tmp/wim_launch_<ts>/plan.json
    python -m nodes.ai_server --package wim_description --connect tcp/127.0.0.1:7447

Serving (every hosted policy): ``plem/<robot>/ai/infer`` (an InferRequest naming the policy,
default ``default_policy``), ``plem/<robot>/ai/policy/<name>/infer``, and the openpi
WebSocket protocol on ``host:port`` (127.0.0.1:8000, openpi's default; plem-launch
``ai_host:=``/``ai_port:=``) for the default policy. Running: ``ai/start`` builds a policy
(a hosted name, or a policy type with parameters) and runs it in closed loop through the
safety filter to the joint trajectory controller; ``ai/stop`` stops it (the arm brakes and
holds); ``ai/status`` at 2 Hz and on every change.

Parameters: ``host``, ``port``, ``openpi`` (serve the WebSocket protocol, default true),
``api_key`` (or PLEM_AI_API_KEY; required to bind beyond loopback), ``policies``
({name: {type, params}}; default {hold: {type: hold}}), ``default_policy`` (hold);
for openpi ``max_message_bytes`` (16 MiB), ``max_connections`` (4) and ``origins`` (the
browser origins allowed besides its own: a web page is a stranger).
"""

from __future__ import annotations

import asyncio
import errno
import os
import sys
import threading
import time
from typing import Any

import msgspec
import numpy as np

from plem_runtime.bus import keys
from plem_runtime.bus.addresses import is_loopback_host
from plem_runtime.bus import messages as m
from plem_runtime.ai.arrays import numeric_array
from plem_runtime.ai.openpi import (MAX_CONNECTIONS, MAX_FRAME_BYTES, PREFIX, STATE_KEY,
                                    OpenpiServer)
from plem_runtime.ai.policies import PolicyContext, available, make_policy, to_array
from plem_runtime.ai.runner import STATUS_HZ, Runner
from plem_runtime import key_chunks
from plem_runtime.bus.session import NO_REPLY, Bus
from plem_runtime.errors import ComponentError, ConfigError, PlemError
from plem_runtime.launch.node_runtime import NodeContext, run_node
from plem_runtime.launch.node_scope import NodeScope

NAME = "ai_server"
#: Imported inside functions at every start, which the fork server imports once for all
#: its children (fork_server.top_level_imports): the policy
#: server's WebSocket (ai.openpi imports it where it serves).
STARTUP_IMPORTS = ("websockets.asyncio.server",)


class PolicySpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    type: str
    params: dict[str, Any] = {}


class AiServerParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    host: str = "127.0.0.1"
    port: int = 8000  # openpi's default port
    openpi: bool = True
    api_key: str | None = None
    policies: dict[str, PolicySpec] = msgspec.field(
        default_factory=lambda: {"hold": PolicySpec(type="hold")})
    default_policy: str = "hold"
    #: openpi: the largest frame (a bigger one closes that client), the clients at once
    #: (the one over is refused), and the browser origins allowed besides this server's own
    max_message_bytes: int = MAX_FRAME_BYTES
    max_connections: int = MAX_CONNECTIONS
    origins: list[str] = []
    # serve ai/start and ai/stop (run policies on the robot); default: when this launch
    # runs the controller manager. A policy host on another machine only hosts policies.
    run_policies: bool | None = None


class Hosted:
    """A served policy: one instance, one call at a time."""

    def __init__(self, name: str, spec: PolicySpec, policy) -> None:
        self.name, self.spec, self.policy = name, spec, policy
        self.lock = threading.Lock()

    def infer(self, obs: m.Observation) -> m.ActionChunk:
        with self.lock:
            t0 = time.perf_counter()
            chunk = self.policy.infer(obs)
            infer_ms = (time.perf_counter() - t0) * 1000.0
        return msgspec.structs.replace(chunk, server_timing={**chunk.server_timing,
                                                             "infer_ms": infer_ms})


def observation_from_openpi(obs: dict, names: list[str]) -> m.Observation:
    if STATE_KEY not in obs:
        raise ValueError(f"the observation has no '{STATE_KEY}' (keys: {sorted(obs)})")
    state = numeric_array(obs[STATE_KEY], STATE_KEY).astype(float)
    if state.shape != (len(names),):
        raise ValueError(f"'{STATE_KEY}' has shape {state.shape}; this robot has "
                         f"{len(names)} joints ({', '.join(names)})")
    extras = {k[len(PREFIX):]: to_array(numeric_array(v, k)) for k, v in obs.items()
              if isinstance(k, str) and k.startswith(PREFIX) and k != STATE_KEY and
              isinstance(v, (np.ndarray, np.generic, list))}
    prompt = obs.get("prompt")
    if prompt is not None and not isinstance(prompt, str):
        raise ValueError("'prompt' must be a string")
    zeros = [0.0] * len(names)
    return m.Observation(stamp=time.time(), joint_names=list(names),
                         positions=state.tolist(), velocities=zeros, efforts=zeros,
                         extras=extras, prompt=prompt)


class AiServer:
    def __init__(self, ctx: NodeContext, bus: Bus, params: AiServerParams) -> None:
        self.ctx, self.bus, self.params = ctx, bus, params
        self.plan = ctx.plan
        self.names = [j.name for j in self.plan.joints]
        self.context = PolicyContext(robot=self.plan.robot_name, joints=list(self.plan.joints),
                                     bus=bus)
        self.hosted: dict[str, Hosted] = {}
        for name, spec in params.policies.items():
            self.hosted[name] = Hosted(name, spec, make_policy(spec.type, spec.params,
                                                                self.context))
        if params.default_policy not in self.hosted:
            raise ConfigError(f"default_policy '{params.default_policy}' is not hosted",
                              what="One of the AI server's policies",
                              why=f"Hosted: {', '.join(self.hosted) or 'none'}",
                              how="Fix default_policy or add it to policies")
        self.lock = threading.Lock()
        self.runner: Runner | None = None
        self.runs_policies = True
        self.last_status = m.AiStatus(stamp=time.time(), state="idle")

    # serving -------------------------------------------------------------------------
    def infer(self, req: m.InferRequest) -> m.ActionChunk:
        name = req.policy or self.params.default_policy
        hosted = self.hosted.get(name)
        if hosted is None:  # another AI server on the network may host it
            return NO_REPLY
        return hosted.infer(req.observation)

    def openpi_infer(self, obs: dict) -> dict:
        hosted = self.hosted[self.params.default_policy]
        chunk = hosted.infer(observation_from_openpi(obs, self.names))
        return {"actions": np.asarray(chunk.positions, dtype=np.float32),
                "server_timing": dict(chunk.server_timing)}

    def metadata(self) -> dict:
        hosted = self.hosted[self.params.default_policy]
        meta = {k: v for k, v in dict(hosted.policy.metadata).items()
                if isinstance(v, (str, int, float, bool, list))}
        return {**meta, "robot": self.plan.robot_name, "policy": hosted.name,
                "policy_type": hosted.spec.type, "joint_names": self.names,
                "action_dim": len(self.names), "server": "plem-runtime ai_server"}

    # running -------------------------------------------------------------------------
    def start(self, req: m.AiStartRequest) -> m.Ack:
        bad = key_chunks.problem(req.controller)
        if bad is not None:  # '*' would have streamed the policy to every controller
            return m.Ack(ok=False, reason=f"controller {req.controller!r:.120} is not a "
                                          f"controller name: {bad}")
        spec = self.hosted[req.policy].spec if req.policy in self.hosted else None
        kind = spec.type if spec else req.policy
        params = {**(spec.params if spec else {}), **req.params}
        with self.lock:
            self._stop_runner()
            try:
                policy = make_policy(kind, params, self.context)
                runner = Runner(self.bus, list(self.plan.joints), policy, req.policy, req,
                                on_status=self._publish)
                runner.start()
            except PlemError as exc:
                self.ctx.log.warning("ai/start %s refused: %s", req.policy, exc.title)
                return m.Ack(ok=False, reason=f"{exc.title}: {exc.why}. {exc.how}".strip())
            self.runner = runner
        self.ctx.log.info("running policy '%s' (%s) on %s at %g fps", req.policy, kind,
                          req.controller, req.fps)
        return m.Ack(ok=True)

    def stop(self, _req=None) -> m.Ack:
        with self.lock:
            was = self._stop_runner()
        return m.Ack(ok=True, reason="" if was else "no policy was running")

    def _stop_runner(self) -> bool:
        runner, self.runner = self.runner, None
        if runner is None:
            return False
        runner.stop()
        self.last_status = runner.status()
        self.ctx.log.info("policy '%s' stopped", runner.policy_name)
        return True

    def _publish(self, status: m.AiStatus) -> None:
        self.last_status = status
        self.bus.publish(keys.AI_STATUS, status)

    def idle_status(self, _tick: int) -> None:
        """The status timer's tick (STATUS_HZ): while no policy runs, the last status again
        (a running one publishes its own); nothing once the node stops."""
        if self.runner is None and self.runs_policies and not self.ctx.stop.is_set():
            self.bus.publish(keys.AI_STATUS, msgspec.structs.replace(
                self.last_status, stamp=time.time()))

    def close(self) -> None:
        with self.lock:
            self._stop_runner()
        for hosted in self.hosted.values():
            close = getattr(hosted.policy, "close", None)
            if close is not None:
                close()


class OpenpiThread:
    """The openpi WebSocket server for the default policy, on an asyncio loop in a thread of
    its own: listening once entered (or a ComponentError saying why it cannot), stopped and
    joined on exit."""

    def __init__(self, server: AiServer, params: AiServerParams, api_key: str | None) -> None:
        self.params = params
        self.openpi = OpenpiServer(server.openpi_infer, server.metadata(), host=params.host,
                                   port=params.port, api_key=api_key,
                                   max_message_bytes=params.max_message_bytes,
                                   max_connections=params.max_connections,
                                   origins=params.origins)
        self.loop = asyncio.new_event_loop()
        self.stop_async = asyncio.Event()
        self.ready = threading.Event()
        self.error: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, name="openpi", daemon=True)

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self.openpi.serve(self.stop_async, self.ready.set))
        except BaseException as exc:  # reported in the node's thread (__enter__)
            self.error.append(exc)
            self.ready.set()

    def __enter__(self) -> "OpenpiThread":
        self.thread.start()
        self.ready.wait(10.0)
        if self.error:
            exc, params = self.error[0], self.params
            raise ComponentError(
                f"The AI server cannot listen on {params.host}:{params.port}",
                what="A free TCP port for the openpi policy server",
                why=getattr(exc, "strerror", None) or str(exc),
                how="Choose another port with ai_port:= (another policy server may hold "
                    "it), or openpi: false in the ai_server parameters",
                # a port in use may be let go; any other reason stays
                restart_heals=getattr(exc, "errno", None) == errno.EADDRINUSE) from None
        return self

    def __exit__(self, *exc) -> None:
        self.loop.call_soon_threadsafe(self.stop_async.set)
        self.thread.join(5.0)
        self.loop.close()


def load_params(ctx: NodeContext) -> tuple[AiServerParams, str | None]:
    """The AI server's parameters and its API key, checked: no openpi beyond loopback
    without a key, and only policy types that are installed."""
    try:
        params = msgspec.convert(ctx.params, AiServerParams)
    except msgspec.ValidationError as exc:
        raise ConfigError("Invalid parameter for ai_server", what="host, port, openpi, "
                          "api_key, policies ({name: {type, params}}), default_policy, "
                          "max_message_bytes, max_connections, origins, run_policies",
                          why=str(exc), how="Fix the ai_server parameters") from None
    api_key = params.api_key or os.environ.get("PLEM_AI_API_KEY") or None
    if params.openpi and not is_loopback_host(params.host) and not api_key:
        raise ComponentError(
            f"The AI server refuses to listen on {params.host} without an API key",
            what="An API key (PLEM_AI_API_KEY or the api_key parameter) for any address "
                 "beyond loopback",
            why="No key is configured, so anyone on the network could use the policy server",
            how="Set PLEM_AI_API_KEY (clients send 'Authorization: Api-Key <key>'), or keep "
                "ai_host:=127.0.0.1")
    unknown = [s.type for s in params.policies.values() if s.type not in available()]
    if unknown:
        raise ConfigError(f"Unknown policy type '{unknown[0]}'",
                          what="A policy registered under the entry-point group "
                               "'plem.policies'",
                          why=f"Available: {', '.join(available())}",
                          how="Install the package providing it, or use a built-in")
    return params, api_key


def serve(scope: NodeScope, server: AiServer, params: AiServerParams, plan) -> None:
    """Inference for every hosted policy; ai/start and ai/stop where this server runs
    policies on the robot (by default: when this launch runs the controller manager)."""
    scope.serve(keys.AI_INFER, server.infer, threaded=True)
    for name in server.hosted:
        scope.serve(keys.AI_POLICY_INFER,
                    lambda req, name=name: server.hosted[name].infer(req.observation),
                    threaded=True, name=name)
    run_policies = params.run_policies
    if run_policies is None:
        cm = plan.components.get("controller_manager")
        run_policies = bool(cm and cm.enabled)
    server.runs_policies = run_policies
    if run_policies:
        scope.serve(keys.AI_START, server.start, threaded=True)
        scope.serve(keys.AI_STOP, server.stop, threaded=True)


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    import logging

    logging.getLogger("websockets").setLevel(logging.WARNING)
    params, api_key = load_params(ctx)
    # on the way out: the running policy first (the arm brakes and holds), then the token,
    # the lanes, openpi, the status timer, the queryables, and the policies last
    with Bus.for_plan(plan, NAME) as bus, NodeScope(bus, log) as scope:
        server = AiServer(ctx, bus, params)
        scope.callback(server.close)
        serve(scope, server, params, plan)
        scope.timer(1.0 / STATUS_HZ, server.idle_status, name="ai-status")
        if params.openpi:
            scope.enter_context(OpenpiThread(server, params, api_key))
        scope.token(keys.ALIVE, component=NAME)
        where = f"; openpi on ws://{params.host}:{params.port}" if params.openpi else ""
        log.info("AI server ready for robot '%s': hosting %s%s%s", plan.robot_name,
                 ", ".join(server.hosted), where,
                 "" if server.runs_policies else " (hosting only: no controller manager here)")
        ctx.stop.wait()
        server.stop()
    log.info("AI server stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
