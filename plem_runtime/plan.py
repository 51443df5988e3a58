"""The launch plan: the inert, printable result of resolving a bringup.

``plem-launch`` resolves a description package and its arguments into a :class:`LaunchPlan`,
writes it to ``<launch folder>/plan.json`` and starts the components; each component reads
only the plan (its own :class:`ComponentPlan` and the shared robot data), never the package.
A standalone run of a node (``python -m nodes.rt_driver --package X``) builds the same plan
in memory (plem_runtime.launch.standalone); plem_runtime.launch.description_to_plan turns a
loaded description into the plan's joints and hardware.

The plan is the contract between launch and every component, so it sits below every part.
Every component's parameters are a typed config of its own part (``RtDriverConfig`` in
plem_runtime.rt.driver_config, ...): every field has its unit and safety meaning, and
:func:`load_config` names the key and the bad value.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, TypeVar

import msgspec

from plem_runtime import secrets
from plem_runtime.errors import ConfigError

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
    sources: dict[str, str] = {}  # limit kind -> the file it came from (JointLimits.sources)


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
    """One component of the registry, as this launch runs it (plem_runtime.launch.Component)."""

    name: str
    enabled: bool
    reason: str = ""  # why it is on or off, for --print and the logs
    node: str = ""  # the module the supervisor runs (python -P -m <node>)
    after: list[str] = []  # started after these, when they are enabled
    params: dict[str, Any] = {}
    #: Its whole restart policy as resolved: RestartPolicy's defaults with the registry's and
    #: the launch file's overrides (every key of plem_runtime.launch.restart_policy's
    #: RestartPolicy, so plan.json shows every number).
    restart: dict[str, Any] = {}
    realtime: str = ""  # what its systemd unit allows: "loop", "priority" or ""
    #: Its parameters that are secret besides those named like one (plem_runtime.secrets).
    secret_params: list[str] = []
    #: The secret environment variables it gets, and no other component does.
    secret_env: list[str] = []

    @property
    def holds_secrets(self) -> bool:
        """Has it secret parameters (so that it reads a plan of its own)?"""
        return secrets.strip(self.params, self.secret_params) != self.params

    def shown_params(self) -> dict[str, Any]:
        """Its parameters as logs and ``--print`` show them: secrets redacted."""
        return secrets.redact(self.params, self.secret_params)

    def secret_values(self) -> list[str]:
        """Its secret parameters' values, to mask them in output."""
        return secrets.values(self.params, self.secret_params)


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
    #: parallel: every component starts at once and waits in its own process for what it
    #: needs (the controller manager for the RT driver's segment); ordered: each starts once
    #: the components it starts after run. Ready is a token either way; the stop is ordered.
    start: str = "parallel"
    #: The bringup file this plan came from (the integrated launcher, a profile, a package's).
    bringup: str | None = None
    #: use_mock_hardware:=true: each <ros2_control> block that runs in simulation instead;
    #: and which simulator runs the RT driver's arm (simulator:=), when one does.
    simulated: list[str] = []
    #: "kinematic" or "mujoco" when the RT driver runs a simulated arm, else "".
    simulator: str = ""

    def component(self, name: str) -> ComponentPlan:
        return self.components.get(name) or ComponentPlan(name=name, enabled=False)

    def secret_env(self) -> dict[str, list[str]]:
        """Each component's secret environment variables (plem_runtime.secrets)."""
        return {name: c.secret_env for name, c in self.components.items()}

    def secret_values(self, environ: Mapping[str, str]) -> list[str]:
        """Every secret this launch holds: the components' secret parameters and the secret
        variables of ``environ`` (to mask them wherever they would be printed)."""
        names = secrets.secret_env_names(environ, (n for c in self.components.values()
                                                   for n in c.secret_env))
        return [v for c in self.components.values() for v in c.secret_values()] + \
            [environ[k] for k in names]

    def for_component(self, owner: str | None = None) -> "LaunchPlan":
        """The plan as ``owner`` may read it: every other component's secret parameters
        left out (None: everyone's, the shared ``plan.json``)."""
        return msgspec.structs.replace(self, components={
            name: c if name == owner else msgspec.structs.replace(
                c, params=secrets.strip(c.params, c.secret_params))
            for name, c in self.components.items()})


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
        value = secrets.redact(params).get(key.split(".")[0], "?")
        raise ConfigError(
            f"Invalid parameter for {where}",
            what=f"Parameters of {where} as documented in {cls.__module__}.{cls.__name__}",
            why=f"{text} (key: {key}, value: {value!r})",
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
