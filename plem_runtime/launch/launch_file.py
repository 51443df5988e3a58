"""Launch files: a declarative description of a bringup, as data (ROS2's LaunchDescription).

A package's ``launch/bringup.launch.py`` defines ``generate_bringup()`` returning a
:class:`Bringup`: which description package, which components start, their parameters, and
an optional ``on_ready`` hook for robot-specific start-up logic. ``plem-launch <package>
<launch_file>`` loads it, applies the command-line arguments over it (they win), resolves it
into a plan and runs it::

    from plem_runtime.launch import Bringup

    def generate_bringup() -> Bringup:
        return Bringup(description_package="my_robot_description", ai_server=False)

A launch file only builds data: it starts nothing and never calls the supervisor.
"""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal

from plem_runtime.errors import UsageError

#: Components in start order (dependencies first).
COMPONENTS = ("rt_driver", "controller_manager", "planner", "bridge", "ai_server")

PlannerSwitch = Literal["auto", "true", "false"]


@dataclass(frozen=True)
class Bringup:
    """What to bring up. Every field mirrors a ``plem-launch`` argument of the same name."""

    description_package: str = "wim_description"
    robot_name: str | None = None  # default: the package name without _description
    urdf_file: str | None = None
    srdf_file: str | None = None
    #: The RT driver: shared memory, the fixed-rate loop, the safety last line.
    rt_driver: bool = True
    #: ros2_control's place: hardware interface and joint trajectory controller.
    controller_manager: bool = True
    #: MoveIt's place; "auto" starts it only when the package has an SRDF.
    planner: bool | PlannerSwitch = "auto"
    #: rosbridge-compatible WebSocket gateway and dashboard.
    bridge: bool = True
    #: Learned-policy server.
    ai_server: bool = True
    #: Per-component parameters: {"rt_driver": {"rate": 500}, ...}.
    parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Per-component restart policy overrides: {"bridge": {"mode": "always"}, ...}; the keys
    #: of plem_runtime.launch.supervisor.RestartPolicy.
    restart: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Robot-specific start-up logic, called once every enabled component is ready.
    on_ready: Callable[..., Any] | None = None

    def arguments(self) -> dict[str, str]:
        """The bringup as ``plem-launch`` arguments (name -> string value)."""
        out: dict[str, str] = {"description_package": self.description_package}
        for name in ("robot_name", "urdf_file", "srdf_file"):
            value = getattr(self, name)
            if value is not None:
                out[name] = str(value)
        for name in COMPONENTS:
            value = getattr(self, name)
            out[name] = str(value).lower() if isinstance(value, bool) else str(value)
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
    return bringup


def render_launch_file(package: str) -> str:
    """The launch file `plem create-description` writes into a new package."""
    return f'''"""bringup.launch.py: the production launcher of {package}.

Spec: launch/ (optional; the scaffold generates it). Run it with
    plem-launch {package} bringup.launch.py
Command-line arguments override what this file says (plem-launch ... ai_server:=true).
Typical edits: switch components on or off, set their parameters, and put robot-specific
start-up logic in on_ready(). Keep this file declarative: it builds data, it starts nothing.
"""

from plem_runtime.launch import Bringup


def on_ready(robot):
    """Robot-specific start-up logic. Runs once, after every enabled component is ready.

    ``robot`` is a plem_runtime.client.RobotClient connected to this robot."""
    # --- robot-specific start-up logic goes here -------------------------------------
    # Example: robot.set_mode("TRAJECTORY"); robot.move_to({{"joint1": 0.0}})
    pass


def generate_bringup() -> Bringup:
    return Bringup(
        description_package="{package}",
        rt_driver=True,           # RT driver: shared memory, 1 kHz loop, safety limits
        controller_manager=True,  # ros2_control: hardware interface + trajectory controller
        planner="auto",           # MoveIt's place: "auto" = only when srdf/ has an SRDF
        bridge=True,              # rosbridge WebSocket gateway + dashboard (127.0.0.1:9090)
        ai_server=False,          # learned-policy server (openpi protocol on 127.0.0.1:8000)
        parameters={{
            "rt_driver": {{"rate": 1000}},  # Hz
        }},
        on_ready=on_ready,
    )
'''
