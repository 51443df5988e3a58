"""Launch files: a declarative description of a bringup, as data (ROS2's LaunchDescription).

A launch file defines ``generate_bringup()`` returning a :class:`Bringup`: which description
package, which components start, their parameters, and an optional ``on_ready`` hook for
robot-specific start-up logic. ``plem-launch <package> <launch_file>`` (or ``plem-launch
<profile>``) loads it, applies the command-line arguments over it (they win), resolves it
into a plan and runs it::

    from plem_runtime.launch import Bringup

    def generate_bringup() -> Bringup:
        return Bringup(description_package="my_robot_description", ai_server=False)

A launch file may start from a shipped profile (``bringup/profiles/``)::

    from plem_runtime.launch import profile

    def generate_bringup():
        return profile("robot_pc").replace(description_package="my_robot_description")

The component types themselves are :class:`Component` entries of the integrated launcher,
``bringup/plem_launch.py``: the component registry. A launch file that names no
``components`` runs those. A launch file only builds data: it starts nothing and never calls
the supervisor.
"""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping

from plem_runtime.errors import UsageError

Switch = Literal["auto", "true", "false"]


@dataclass(frozen=True)
class Component:
    """One component type: a process the supervisor starts, as one entry of the registry.

    Adding a component type is one such entry in ``bringup/plem_launch.py`` (and its node
    module): the launch arguments, the plan, the supervisor and the systemd units read it."""

    #: The name: its ``name:=true|false`` switch, its key segment and its liveliness token.
    name: str
    #: The module the supervisor runs as ``python -P -m <node> --plan <plan.json>``.
    node: str
    #: One line for ``plem-launch --help``.
    summary: str
    #: The default of its switch; "auto" starts it only when ``auto_when`` holds.
    enabled: bool | Literal["auto"] = True
    #: Components it starts after (once those that are enabled run) and stops before.
    after: tuple[str, ...] = ()
    #: Its restart policy (the keys of plem_runtime.launch.restart_policy.RestartPolicy);
    #: a launch file's ``restart=`` overrides single keys.
    restart: Mapping[str, Any] = field(default_factory=dict)
    #: plem-launch arguments that set one of its parameters: {"bridge_port": "port"}.
    arguments: Mapping[str, str] = field(default_factory=dict)
    #: What its systemd unit allows: "loop" (SCHED_FIFO, mlockall, the CPU affinity),
    #: "priority" (SCHED_FIFO only) or "" (neither).
    realtime: Literal["", "loop", "priority"] = ""
    #: What "auto" waits for, and what "true" needs (else an error): "srdf", the package
    #: has an SRDF (the planner); "rt_hardware", a <ros2_control> block uses the RT driver's
    #: plugin hardware/HardwareInterface (with only mock or vendor hardware, the controller
    #: manager owns and publishes the joint state, as ros2_control's joint_state_broadcaster).
    #: "": the switch is true or false.
    auto_when: Literal["", "srdf", "rt_hardware"] = ""
    #: Parameters set under use_mock_hardware:=true (the RT driver: the simulated backend).
    mock_params: Mapping[str, Any] = field(default_factory=dict)
    #: Its secret parameters, beside those named like one (token, key, secret, password:
    #: plem_runtime.secrets): redacted wherever they are shown, and only in its own plan.
    secret_params: tuple[str, ...] = ()
    #: The secret environment variables it reads: only it gets them (any other PLEM_* one
    #: named like a secret reaches no component).
    secret_env: tuple[str, ...] = ()


def switch_value(value: bool | str) -> Switch:
    """A switch as plem-launch spells it: true, false or auto."""
    return str(value).lower() if isinstance(value, bool) else str(value)  # type: ignore


class Bringup:
    """What to bring up. Every field mirrors a ``plem-launch`` argument of the same name;
    component switches are keywords named after the component (``ai_server=False``)."""

    __slots__ = ("description_package", "robot_name", "urdf_file", "srdf_file", "switches",
                 "parameters", "restart", "arguments", "requires", "components", "on_ready",
                 "source")

    def __init__(self, description_package: str = "wim_description",
                 robot_name: str | None = None, urdf_file: str | None = None,
                 srdf_file: str | None = None, *,
                 parameters: Mapping[str, Mapping[str, Any]] | None = None,
                 restart: Mapping[str, Mapping[str, Any]] | None = None,
                 arguments: Mapping[str, str] | None = None,
                 requires: tuple[str, ...] = (),
                 components: tuple[Component, ...] | None = None,
                 on_ready: Callable[..., Any] | None = None,
                 source: str | None = None,
                 **switches: bool | str) -> None:
        put = object.__setattr__
        put(self, "description_package", description_package)
        #: default: the package name without _description
        put(self, "robot_name", robot_name)
        put(self, "urdf_file", urdf_file)
        put(self, "srdf_file", srdf_file)
        #: Component switches: {"ai_server": False, "planner": "auto"}; checked against the
        #: components when the bringup is resolved.
        put(self, "switches", dict(switches))
        #: Per-component parameters: {"rt_driver": {"rate": 500}, ...}.
        put(self, "parameters", {k: dict(v) for k, v in (parameters or {}).items()})
        #: Per-component restart policy overrides: {"bridge": {"mode": "always"}}.
        put(self, "restart", {k: dict(v) for k, v in (restart or {}).items()})
        #: Any other plem-launch argument, as on the command line: {"zenoh_connect": "..."}.
        put(self, "arguments", dict(arguments or {}))
        #: Arguments the user must give on the command line (a profile's zenoh_connect).
        put(self, "requires", tuple(requires))
        #: The component registry this bringup runs; None: the integrated launcher's.
        put(self, "components", tuple(components) if components is not None else None)
        #: Robot-specific start-up logic, called once every enabled component is ready.
        put(self, "on_ready", on_ready)
        #: The file it was loaded from (set by load_launch_file), for --print.
        put(self, "source", source)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("a Bringup is immutable; use .replace(...)")

    def __getattr__(self, name: str) -> Any:  # bringup.ai_server: a component switch
        switches = object.__getattribute__(self, "switches")
        if name in switches:
            return switches[name]
        raise AttributeError(name)

    def _fields(self) -> dict[str, Any]:
        out = {name: getattr(self, name) for name in self.__slots__ if name != "switches"}
        out.update(self.switches)
        return out

    def replace(self, **changes: Any) -> "Bringup":
        """A copy with ``changes`` (fields or switches); parameters, restart and arguments
        are merged per key, so a launch file adds to a profile rather than resetting it."""
        fields = self._fields()
        for merged in ("parameters", "restart"):
            if merged in changes:
                both = {k: dict(v) for k, v in fields[merged].items()}
                for comp, values in changes.pop(merged).items():
                    both.setdefault(comp, {}).update(values)
                fields[merged] = both
        if "arguments" in changes:
            fields["arguments"] = {**fields["arguments"], **changes.pop("arguments")}
        fields.update(changes)
        fields["source"] = changes.get("source")
        return Bringup(**fields)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Bringup) and self._fields() == other._fields()

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v!r}" for k, v in self._fields().items()
                          if v not in (None, {}, ()) and k != "source")
        return f"Bringup({shown})"

    def arguments_as_given(self) -> dict[str, str]:
        """The bringup as ``plem-launch`` arguments (name -> string value)."""
        out: dict[str, str] = dict(self.arguments)
        out["description_package"] = self.description_package
        for name in ("robot_name", "urdf_file", "srdf_file"):
            value = getattr(self, name)
            if value is not None:
                out[name] = str(value)
        for name, value in self.switches.items():
            out[name] = switch_value(value)
        return out


def load_launch_file(path: Path) -> Bringup:
    """Import a launch file and return its Bringup; a WHAT/WHY/HOW error for every way it
    can be wrong (missing, a syntax error, no generate_bringup, the wrong return type)."""
    shown = str(path)
    if not path.is_file():
        raise UsageError(
            f"Launch file not found: {shown}",
            what="A launch file in the package's launch/ folder, e.g. bringup.launch.py",
            why=f"'{shown}' does not exist",
            how="Create it with `plem create-description`, or name an existing launch file",
        )
    spec = importlib.util.spec_from_file_location(f"plem_launch_file_{abs(hash(shown))}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        raise UsageError(
            f"Launch file {path.name} has a syntax error",
            what="A Python launch file that defines generate_bringup()",
            why=f"line {exc.lineno}: {exc.msg}", how="Fix the line", file=shown, line=exc.lineno,
        ) from None
    except Exception as exc:
        raise UsageError(
            f"Launch file {path.name} failed to load",
            what="A launch file that only builds data when imported",
            why=f"{type(exc).__name__}: {exc}", how="Fix the launch file", file=shown,
        ) from None
    make = getattr(module, "generate_bringup", None)
    if not callable(make):
        raise UsageError(
            f"Launch file {path.name} has no generate_bringup()",
            what="def generate_bringup() -> plem_runtime.launch.Bringup",
            why="The module defines no such function",
            how="Add it (see `plem create-description` for an example)", file=shown,
        )
    try:
        bringup = make()
    except Exception as exc:
        raise UsageError(
            f"generate_bringup() in {path.name} raised an error",
            what="generate_bringup() returns a Bringup",
            why=f"{type(exc).__name__}: {exc}", how="Fix the launch file", file=shown,
        ) from None
    if not isinstance(bringup, Bringup):
        raise UsageError(
            f"generate_bringup() in {path.name} did not return a Bringup",
            what="generate_bringup() returns plem_runtime.launch.Bringup(...)",
            why=f"It returned {type(bringup).__name__}", how="Return a Bringup", file=shown,
        )
    sys.modules.pop(spec.name, None)
    return bringup.replace(source=shown)
