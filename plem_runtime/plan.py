"""The launch plan: the inert, printable result of resolving a bringup.

``plem-launch`` resolves a description package and its arguments into a :class:`LaunchPlan`,
writes it to ``<launch folder>/plan.json`` and starts the components; each component reads
only the plan (its own :class:`ComponentPlan` and the shared robot data), never the package.
A standalone run of a node (``python -m plem_runtime.nodes.rt_driver --package X``) builds
the same plan in memory with :func:`plan_for`.

Every component's parameters are a typed config (``RtDriverConfig``, ...): every field has
its unit and safety meaning, and :func:`load_config` names the key and the bad value.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal, TypeVar

import msgspec

from .errors import ConfigError

T = TypeVar("T")
PLAN_VERSION = 1


class JointPlan(msgspec.Struct, frozen=True, kw_only=True):
    """One actuated joint with its effective limits (rad or m, s) and start position."""

    name: str
    type: str
    min_position: float | None
    max_position: float | None
    max_velocity: float
    max_acceleration: float
    max_jerk: float
    max_effort: float | None = None
    initial: float = 0.0  # the SRDF "home" when there is one, else 0 (clamped into range)


class InterfacePlan(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    command_interfaces: list[str]
    state_interfaces: list[str]
    initial_values: dict[str, float] = {}


class HardwarePlan(msgspec.Struct, frozen=True, kw_only=True):
    """One <ros2_control> block."""

    name: str
    plugin: str
    params: dict[str, str] = {}
    joints: list[InterfacePlan] = []


class ZenohPlan(msgspec.Struct, frozen=True, kw_only=True):
    #: What components connect to: the supervisor's router (or a remote one).
    connect: list[str]
    #: What the supervisor's router listens on (empty when no router runs here).
    listen: list[str] = []
    #: Other hosts' routers this host's router (or, without one, the components) join.
    remote: list[str] = []
    #: The router's Zenoh config file (zenoh_config:=, or the security profile's).
    user_config: str | None = None
    #: The components' client config (the security profile's robot role: TLS, mTLS).
    client_config: str | None = None
    #: The security profile folder (zenoh_security:=), when one is used.
    security: str | None = None


class ComponentPlan(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    enabled: bool
    reason: str = ""  # why it is on or off, for --print and the logs
    params: dict[str, Any] = {}
    restart: dict[str, Any] = {}  # restart policy overrides (supervisor.RestartPolicy keys)


class LaunchPlan(msgspec.Struct, frozen=True, kw_only=True):
    version: int = PLAN_VERSION
    robot_name: str
    package: str
    package_path: str
    launch_dir: str | None = None
    urdf_file: str  # the expanded URDF
    srdf_file: str | None = None
    dof: int
    joints: list[JointPlan]
    hardware: list[HardwarePlan] = []
    controllers_file: str | None = None
    kinematics_file: str | None = None
    components: dict[str, ComponentPlan] = {}
    zenoh: ZenohPlan
    log_level: str = "info"

    def component(self, name: str) -> ComponentPlan:
        return self.components.get(name) or ComponentPlan(name=name, enabled=False)


class RtDriverConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of ``rt_driver``."""

    rate: float = 1000.0  # Hz, the loop rate
    timing: Literal["hybrid", "sleep"] = "hybrid"  # hybrid: sleep, then spin to the deadline
    spin_us: float = 150.0  # us spun before each deadline in hybrid mode
    watchdog_ms: float = 50.0  # ms without controller heartbeat or new command -> stop & hold
    joint_states_hz: float = 100.0  # Hz, joint_states publication (<= rate)
    robot_state_hz: float = 10.0  # Hz, robot_state publication (also sent on every change)
    diagnostics_hz: float = 1.0  # Hz, loop statistics
    backend: str = "sim"  # entry point in plem.backends
    backend_params: dict[str, Any] = {}
    sched_priority: int = 80  # SCHED_FIFO priority when permitted; 0 = do not ask
    cpu: int | None = None  # pin the loop thread to this CPU
    lock_memory: bool = True  # mlockall when permitted
    following_error: float = 0.3  # rad; further from the command than this ...
    following_error_ms: float = 100.0  # ... for this long -> FAULT
    encoder_jump: float = 0.05  # rad beyond what a joint can move between two reads -> FAULT
    switch_interval_us: float = 200.0  # sys.setswitchinterval: GIL hand-over for the loop
    #: "manual": freeze start-up objects, disable the cyclic collector and run a young-
    #: generation pass once a second between cycles; "auto": Python's default.
    gc: Literal["manual", "auto"] = "manual"
    #: Benchmarks: write every period error (us, float32, at most 10 min of cycles) here at
    #: exit. None: off.
    period_log: str | None = None

    def check(self) -> None:
        if not 1.0 <= self.rate <= 10000.0:
            raise ValueError(f"rate {self.rate} Hz is outside 1..10000")
        if not 0 < self.joint_states_hz <= self.rate:
            raise ValueError(f"joint_states_hz {self.joint_states_hz} must be in (0, rate]")
        if self.watchdog_ms <= 1000.0 / self.rate:
            raise ValueError(f"watchdog_ms {self.watchdog_ms} must exceed one cycle")
        for name in ("robot_state_hz", "diagnostics_hz", "following_error",
                     "following_error_ms", "encoder_jump", "switch_interval_us"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")


def load_config(cls: type[T], params: dict[str, Any], *, where: str) -> T:
    """Build a typed config from a parameter mapping; a ConfigError names the key and value."""
    try:
        config = msgspec.convert(params, cls, strict=False)
        check = getattr(config, "check", None)
        if check is not None:
            check()
        return config
    except msgspec.ValidationError as exc:
        text = str(exc)
        key = text.rsplit("`$.", 1)[-1].rstrip("`") if "`$." in text else "?"
        raise ConfigError(
            f"Invalid parameter for {where}",
            what=f"Parameters of {where} as documented in plem_runtime.plan.{cls.__name__}",
            why=f"{text} (key: {key}, value: {params.get(key.split('.')[0], '?')!r})",
            how=f"Fix or remove the parameter '{key}'") from None
    except ValueError as exc:
        raise ConfigError(
            f"Invalid parameter for {where}",
            what=f"Parameters of {where} in their documented ranges", why=str(exc),
            how="Fix the value") from None


def read_plan(path: Path) -> LaunchPlan:
    try:
        return msgspec.json.decode(Path(path).read_bytes(), type=LaunchPlan)
    except OSError as exc:
        raise ConfigError(f"Cannot read the launch plan {path}", what="A plan.json written by "
                          "plem-launch", why=exc.strerror or str(exc),
                          how="Start components through plem-launch") from None
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise ConfigError(f"Invalid launch plan {path}", what="A plan.json written by the "
                          "same plem-runtime version", why=str(exc),
                          how="Re-run plem-launch to regenerate it") from None


def joints_from(description) -> list[JointPlan]:
    """The plan's joints from a loaded Description: limits, and the SRDF home as start."""
    home = {}
    if description.srdf is not None:
        for state in description.srdf.group_states:
            if state.name == "home":
                home.update(state.values)
    out = []
    for name in description.model.actuated:
        lim = description.limits[name]
        initial = home.get(name, 0.0)
        if lim.min_position is not None:
            initial = min(max(initial, lim.min_position), lim.max_position)
        out.append(JointPlan(
            name=name, type=description.model.joints[name].type,
            min_position=lim.min_position, max_position=lim.max_position,
            max_velocity=lim.max_velocity, max_acceleration=lim.max_acceleration,
            max_jerk=lim.max_jerk, max_effort=lim.max_effort, initial=initial))
    return out


def hardware_from(description) -> list[HardwarePlan]:
    out = []
    for block in description.model.ros2_control:
        joints = []
        for j in block.joints:
            initial = {}
            for itf in j.state_interfaces:
                raw = itf.params.get("initial_value")
                if raw is not None:
                    try:
                        initial[itf.name] = float(raw)
                    except ValueError:
                        pass
            joints.append(InterfacePlan(name=j.name, command_interfaces=j.command_names(),
                                        state_interfaces=j.state_names(),
                                        initial_values=initial))
        out.append(HardwarePlan(name=block.name, plugin=block.plugin or "", params=block.params,
                                joints=joints))
    return out
