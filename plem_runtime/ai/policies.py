"""Policies: an observation in, an action chunk (the next N joint targets) out.

A policy is a class registered under the entry-point group ``plem.policies``::

    [project.entry-points."plem.policies"]
    my_policy = "my_package.policy:MyPolicy"

constructed as ``MyPolicy(params, context)``: ``params`` a dict (the class converts it to
its own typed ``Params`` struct, so a wrong parameter is a clear error) and ``context`` a
:class:`PolicyContext` (robot name, joints, the Zenoh bus). It has ``metadata`` (a dict),
``reset()`` (a new episode) and ``infer(observation) -> ActionChunk``; ``close()`` is
optional. ``infer`` may raise :class:`PolicyError`; the runner counts it and holds.

Built-ins: ``hold`` (stay where you are), ``replay`` (a recorded joint trajectory: a
``plem record`` bag, CSV or JSON, at its own rate), ``remote_zenoh`` (a process answering
``plem/<robot>/ai/policy/<name>/infer``), ``remote_openpi`` (an openpi policy server).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np

from plem_runtime.ai.arrays import array_from_bytes, numeric_array
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.errors import ConfigError, RuntimeFault
from plem_runtime.plan import JointPlan
from plem_runtime.plugins import POLICIES_GROUP, installed, load
from plem_runtime.recordings.recording import (DEFAULT_RATE, MAX_RECORDING_BYTES,
                                               joint_trajectory, load_recording)


class PolicyError(RuntimeFault, RuntimeError):
    """A policy could not answer (remote gone, timeout, bad reply)."""


@dataclass
class PolicyContext:
    robot: str
    joints: list[JointPlan]
    bus: Any = None  # plem_runtime.bus.session.Bus, for policies that talk over Zenoh
    extra: dict = field(default_factory=dict)

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]


def params_of(cls_params: type, params: dict, policy: str):
    try:
        return msgspec.convert(params or {}, cls_params)
    except msgspec.ValidationError as exc:
        fields = ", ".join(f for f in cls_params.__struct_fields__) or "none"
        raise ConfigError(f"Invalid parameters for policy '{policy}'",
                          what=f"The policy's parameters: {fields}", why=str(exc),
                          how="Fix the parameters given to ai/start or the AI server's "
                              "policies") from None


# --- arrays -------------------------------------------------------------------------------
def to_array(a) -> m.Array:
    """A numeric array as a message (never an object array's pointers)."""
    a = np.ascontiguousarray(numeric_array(a))
    return m.Array(dtype=a.dtype.str, shape=list(a.shape), data=a.tobytes())


def from_array(a: m.Array) -> np.ndarray:
    """A message's array (a sensor's reading: anyone may put one), numeric only."""
    return array_from_bytes(a.data, a.dtype, a.shape, "array")


# --- built-ins ----------------------------------------------------------------------------
class HoldPolicy:
    """Keeps the current position: N copies of the observed positions."""

    class Params(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
        chunk_size: int = 10
        dt: float = 1.0 / 30.0

    def __init__(self, params: dict, context: PolicyContext) -> None:
        self.p = params_of(self.Params, params, "hold")
        self.metadata = {"policy": "hold", "action_horizon": self.p.chunk_size,
                         "dt": self.p.dt}

    def reset(self) -> None:
        pass

    def infer(self, obs: m.Observation) -> m.ActionChunk:
        return m.ActionChunk(joint_names=list(obs.joint_names),
                             positions=[list(obs.positions)] * self.p.chunk_size,
                             dt=self.p.dt, observation_stamp=obs.stamp)


class ReplayPolicy:
    """Plays a recording's joint trajectory at its own rate, from the first ``infer`` on:
    a ``plem record`` bag, or a CSV or JSON trajectory
    (:mod:`plem_runtime.recordings.recording` says what each holds; ``rate`` spaces the rows
    of one without times). Actions are ``dt`` apart (default: the recording's median
    spacing), interpolated in the recording at exactly the times they are for, so chunks
    answering different observations agree. After the end it holds the last point, or loops
    with ``loop``."""

    class Params(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
        file: str
        chunk_size: int = 10
        rate: float = DEFAULT_RATE  # Hz, for files without times
        dt: float | None = None  # resample to this spacing; default: the file's own
        loop: bool = False

    def __init__(self, params: dict, context: PolicyContext) -> None:
        self.p = params_of(self.Params, params, "replay")
        path = Path(self.p.file)  # named by whoever calls ai/start: a bounded read
        names, times, rows = joint_trajectory(
            load_recording(path, self.p.rate, max_bytes=MAX_RECORDING_BYTES), path)
        expected = context.joint_names
        missing = [n for n in expected if n not in names]
        if missing:
            raise ConfigError(f"The recording {self.p.file} lacks joints of this robot",
                              what=f"A column per joint: {', '.join(expected)}",
                              why=f"Missing: {', '.join(missing)}",
                              how="Record every joint, or fix the header row")
        order = [names.index(n) for n in expected]
        rows = rows[:, order]
        spacing = np.diff(times)
        dt = self.p.dt or (float(np.median(spacing)) if len(spacing) else 1.0 / self.p.rate)
        self.times, self.rows = times, rows
        self.duration = float(times[-1])
        self.dt = dt
        self.names = expected
        self.start: float | None = None
        self.metadata = {"policy": "replay", "file": Path(self.p.file).name,
                         "action_horizon": self.p.chunk_size, "dt": dt,
                         "duration": self.duration, "joint_names": expected}

    def reset(self) -> None:
        self.start = None

    def infer(self, obs: m.Observation) -> m.ActionChunk:
        if self.start is None:
            self.start = obs.stamp
        # the recording at exactly the times the actions are for (linear between samples)
        t = obs.stamp - self.start + self.dt * np.arange(1, self.p.chunk_size + 1)
        if self.p.loop and self.duration > 0:
            t = np.mod(t, self.duration)
        t = np.clip(t, 0.0, self.duration)
        actions = np.stack([np.interp(t, self.times, self.rows[:, j])
                            for j in range(self.rows.shape[1])], axis=1)
        return m.ActionChunk(joint_names=list(self.names), positions=actions.tolist(),
                             dt=self.dt, observation_stamp=obs.stamp)


#: s: the longest a remote policy's answer is waited for (the ``timeout`` a caller of
#: ai/start gives is at most this: a longer one held the runner's worker)
MAX_POLICY_TIMEOUT = 10.0
PolicyTimeout = Annotated[float, msgspec.Meta(gt=0, le=MAX_POLICY_TIMEOUT)]


class RemoteZenohPolicy:
    """Asks ``plem/<robot>/ai/policy/<name>/infer``: another AI server (on a GPU host) or
    any Zenoh client answering that key with an ActionChunk."""

    class Params(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
        name: str
        timeout: PolicyTimeout = 1.0  # s to wait for an answer
        policy: str = ""  # the remote server's hosted policy (default: ``name``)

    def __init__(self, params: dict, context: PolicyContext) -> None:
        self.p = params_of(self.Params, params, "remote_zenoh")
        if context.bus is None:
            raise ConfigError("remote_zenoh needs a Zenoh session", what="A bus",
                              why="The policy was built without one",
                              how="Run it inside the AI server")
        self.bus, self.robot = context.bus, context.robot
        self.metadata = {"policy": "remote_zenoh", "name": self.p.name,
                         "key": keys.AI_POLICY_INFER.format(robot=context.robot,
                                                            name=self.p.name)}

    def reset(self) -> None:
        pass

    def infer(self, obs: m.Observation) -> m.ActionChunk:
        from plem_runtime.errors import ZenohError

        try:
            return self.bus.request(keys.AI_POLICY_INFER,
                                    m.InferRequest(observation=obs, policy=self.p.policy),
                                    timeout=self.p.timeout, name=self.p.name)
        except ZenohError as exc:
            raise PolicyError(f"{exc.title}: {exc.why}") from None
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise PolicyError(f"bad reply from the remote policy: {exc}") from None


def observation_dict(obs: m.Observation) -> dict:
    """An Observation in openpi's naming."""
    out: dict[str, Any] = {"observation/state": np.asarray(obs.positions, dtype=np.float32)}
    for name, arr in obs.extras.items():
        out[f"observation/{name}"] = from_array(arr)
    if obs.prompt is not None:
        out["prompt"] = obs.prompt
    return out


class RemoteOpenpiPolicy:
    """A remote openpi policy server (``uri`` or ``host``/``port``, optional ``api_key``).
    openpi replies carry no dt: give the policy's control period as ``dt``."""

    class Params(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
        host: str = "127.0.0.1"
        port: int = 8000
        uri: str = ""  # ws://host:port (overrides host and port)
        api_key: str | None = None
        dt: float = 1.0 / 30.0  # s between actions
        timeout: PolicyTimeout = 2.0  # s to wait for an answer

    def __init__(self, params: dict, context: PolicyContext) -> None:
        from plem_runtime.ai.openpi import OpenpiClient

        self.p = params_of(self.Params, params, "remote_openpi")
        uri = self.p.uri or f"ws://{self.p.host}:{self.p.port}"
        self.client = OpenpiClient(uri, api_key=self.p.api_key, timeout=self.p.timeout)
        self.names = context.joint_names
        self.metadata = {"policy": "remote_openpi", "uri": uri}

    def reset(self) -> None:
        pass

    def infer(self, obs: m.Observation) -> m.ActionChunk:
        from plem_runtime.ai.openpi import OpenpiError

        try:
            reply = self.client.infer(observation_dict(obs))
        except OpenpiError as exc:
            raise PolicyError(str(exc)) from None
        if self.client.metadata:
            self.metadata["server"] = {str(k): v for k, v in self.client.metadata.items()
                                       if isinstance(v, (str, int, float, bool))}
        try:  # the server's reply is a peer's bytes: numbers, or a policy error
            actions = numeric_array(reply["actions"], "actions").astype(float)
        except ValueError as exc:
            raise PolicyError(f"bad reply from the openpi server: {exc}") from None
        if actions.ndim == 1:
            actions = actions[None, :]
        if actions.ndim != 2:
            raise PolicyError(f"actions of shape {actions.shape}: expected N x DOF")
        timing = reply.get("server_timing")
        timing = {str(k): float(v) for k, v in timing.items()
                  if isinstance(v, (int, float))} if isinstance(timing, dict) else {}
        return m.ActionChunk(joint_names=list(obs.joint_names), positions=actions.tolist(),
                             dt=self.p.dt, observation_stamp=obs.stamp, server_timing=timing)

    def close(self) -> None:
        self.client.close()


BUILTIN = {"hold": HoldPolicy, "replay": ReplayPolicy, "remote_zenoh": RemoteZenohPolicy,
           "remote_openpi": RemoteOpenpiPolicy}


def available() -> list[str]:
    return sorted({*BUILTIN, *installed(POLICIES_GROUP)})


def make_policy(kind: str, params: dict, context: PolicyContext):
    """Build the policy registered as ``kind`` (built-ins are registered too)."""
    cls = load(POLICIES_GROUP, kind, "policy") if kind in installed(POLICIES_GROUP) \
        or kind not in BUILTIN else BUILTIN[kind]
    return cls(dict(params or {}), context)

