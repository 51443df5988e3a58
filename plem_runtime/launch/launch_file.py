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

import dataclasses
import importlib.util
import inspect
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping

from plem_runtime.errors import UsageError
from plem_runtime.launch.arguments import DECLARED, FIELDS, argument_field, switch_value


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
    #: A declared launch argument whose value turns it on when its own switch is not given
    #: (the camera: ``cameras:=scene`` is enough; ``camera:=false`` still wins).
    enabled_by: str = ""
    #: Components it starts after (once those that are enabled run) and stops before.
    after: tuple[str, ...] = ()
    #: Its restart policy: the keys of plem_runtime.launch.restart_policy.RestartPolicy
    #: that differ from RestartPolicy's defaults (empty: the defaults); a launch file's
    #: ``restart=`` overrides single keys.
    restart: Mapping[str, Any] = field(default_factory=dict)
    #: Declared plem-launch arguments that also set one of its parameters, for a component
    #: type of your own: {"rate": "rate"}. The shipped ones are named in the argument's
    #: declaration (``Argument(feeds=...)``, plem_runtime.launch.arguments).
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


#: The arguments a Bringup also takes by position, in this order.
POSITIONAL = ("description_package", "robot_name", "urdf_file", "srdf_file")


def _declared_arguments(cls: type) -> type:
    """Give ``cls`` a field per declared launch argument (plem_runtime.launch.arguments),
    with its default, before the class's own fields."""
    annotations: dict[str, Any] = {}
    for name, annotation, default in map(argument_field, FIELDS):
        annotations[name] = annotation
        setattr(cls, name, default)
    annotations.update(cls.__dict__.get("__annotations__", {}))
    cls.__annotations__ = annotations
    return cls


def _mapping_of_mappings(value: Mapping[str, Mapping[str, Any]] | None) -> dict[str, dict]:
    return {k: dict(v) for k, v in (value or {}).items()}


#: How each field of a Bringup is kept (copied, so the caller's dicts never change it).
_KEPT_AS: dict[str, Callable[[Any], Any]] = {
    "parameters": _mapping_of_mappings, "restart": _mapping_of_mappings,
    "arguments": lambda v: dict(v or {}), "requires": tuple,
    "components": lambda v: tuple(v) if v is not None else None,
}


@dataclass(frozen=True, init=False, repr=False)
@_declared_arguments
class Bringup:
    """What to bring up. One keyword per ``plem-launch`` argument (declared in
    plem_runtime.launch.arguments, with the same name and default; ``robot_name`` and the
    three before it also by position), these fields, and a keyword per component switch,
    named after the component (``ai_server=False``)."""

    #: Component switches: {"ai_server": False, "planner": "auto"}; checked against the
    #: components when the bringup is resolved.
    switches: dict[str, bool | str] = field(default_factory=dict)
    #: Per-component parameters: {"rt_driver": {"rate": 500}, ...}.
    parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Per-component restart policy overrides: {"bridge": {"mode": "always"}}.
    restart: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Arguments as on the command line: {"zenoh_connect": "..."} (the keywords' text form).
    arguments: dict[str, str] = field(default_factory=dict)
    #: Arguments the user must give on the command line (a profile's zenoh_connect).
    requires: tuple[str, ...] = ()
    #: The component registry this bringup runs; None: the integrated launcher's.
    components: tuple[Component, ...] | None = None
    #: Robot-specific start-up logic, called once every enabled component is ready.
    on_ready: Callable[..., Any] | None = None
    #: The file it was loaded from (set by load_launch_file), for --print.
    source: str | None = None

    def __init__(self, *positional: Any, **keywords: Any) -> None:
        if len(positional) > len(POSITIONAL):
            raise TypeError(f"Bringup takes at most {len(POSITIONAL)} positional arguments "
                            f"({', '.join(POSITIONAL)}), got {len(positional)}")
        for name, value in zip(POSITIONAL, positional):
            if name in keywords:
                raise TypeError(f"Bringup got two values for {name}")
            keywords[name] = value
        switches = dict(keywords.pop("switches", None) or {})
        for f in dataclasses.fields(self):
            if f.name == "switches":
                continue
            value = keywords.pop(f.name) if f.name in keywords else \
                f.default if f.default is not dataclasses.MISSING else f.default_factory()
            object.__setattr__(self, f.name, _KEPT_AS.get(f.name, lambda v: v)(value))
        switches.update(keywords)  # every other keyword: a component's switch
        object.__setattr__(self, "switches", switches)
        for name in self.arguments:  # the keyword and the text form of one argument
            target = DECLARED[DECLARED[name].field_name] if name in DECLARED else None
            if target is not None and getattr(self, target.name) not in (None, target.default):
                raise TypeError(f"Bringup got two values for {target.name}: {target.name}= "
                                f"and arguments={{'{name}': ...}}")

    def __getattr__(self, name: str) -> Any:  # bringup.ai_server: a component switch
        switches = object.__getattribute__(self, "switches")
        if name in switches:
            return switches[name]
        raise AttributeError(name)

    def _fields(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name != "switches"}
        out.update(self.switches)
        return out

    def replace(self, **changes: Any) -> "Bringup":
        """A copy with ``changes`` (fields or switches); parameters, restart and arguments
        are merged per key, so a launch file adds to a profile rather than resetting it. An
        argument changed as a keyword or in ``arguments`` replaces the other form."""
        fields = self._fields()
        for merged in ("parameters", "restart"):
            if merged in changes:
                both = {k: dict(v) for k, v in fields[merged].items()}
                for comp, values in changes.pop(merged).items():
                    both.setdefault(comp, {}).update(values)
                fields[merged] = both
        arguments = {k: v for k, v in fields["arguments"].items() if k not in changes}
        for name in changes.get("arguments", {}):  # the text form wins over the keyword
            if name in DECLARED:
                target = DECLARED[DECLARED[name].field_name]
                fields[target.name] = target.default
        fields["arguments"] = {**arguments, **changes.pop("arguments", {})}
        fields.update(changes)
        fields["source"] = changes.get("source")
        return Bringup(**fields)

    def __repr__(self) -> str:
        defaults = {a.name: a.default for a in FIELDS}
        shown = ", ".join(f"{k}={v!r}" for k, v in self._fields().items()
                          if v not in (None, {}, (), []) and k != "source"
                          and not (k in defaults and v == defaults[k]))
        return f"Bringup({shown})"

    def arguments_as_given(self) -> dict[str, str]:
        """The bringup as ``plem-launch`` arguments (name -> string value): ``arguments``,
        every keyword that is not its default, and the switches."""
        out: dict[str, str] = dict(self.arguments)
        for arg in FIELDS:
            value = getattr(self, arg.name)
            if value is not None and value != arg.default:
                out[arg.name] = arg.type.text(value)
        for name, value in self.switches.items():
            out[name] = switch_value(value)
        return out


Bringup.__signature__ = inspect.Signature([  # for help(Bringup) and editors
    *(inspect.Parameter(a.name, inspect.Parameter.POSITIONAL_OR_KEYWORD
                        if a.name in POSITIONAL else inspect.Parameter.KEYWORD_ONLY,
                        default=a.default) for a in sorted(
        FIELDS, key=lambda a: POSITIONAL.index(a.name) if a.name in POSITIONAL else 99)),
    *(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default
                        if f.default is not dataclasses.MISSING else f.default_factory())
      for f in dataclasses.fields(Bringup) if f.name not in DECLARED),
    inspect.Parameter("component_switches", inspect.Parameter.VAR_KEYWORD)])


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
