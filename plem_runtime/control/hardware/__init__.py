"""Hardware interfaces: the ``SystemInterface`` protocol and its lifecycle (ros2_control's).

A plugin named in the URDF's ``<plugin>`` tag is a class registered under the entry-point
group ``plem.hardware``; the controller manager creates it with no arguments and drives it:

    on_init(info)  ->  UNCONFIGURED --on_configure-->  INACTIVE --on_activate--> ACTIVE
    ACTIVE --on_deactivate--> INACTIVE --on_cleanup--> UNCONFIGURED;  any --on_shutdown--> FINALIZED
    an error in read/write or a transition --on_error--> UNCONFIGURED (SUCCESS) | FINALIZED

While ACTIVE it calls ``read(time, period)`` then, after the controllers, ``write(time,
period)`` every cycle. Interfaces are plain floats: the plugin fills ``state["<joint>/
<interface>"]`` in read() and reads ``command["<joint>/<interface>"]`` in write(); commands
start as NaN (nothing commanded yet), as in ros2_control.

A plugin subclasses :class:`SystemInterface` (all callbacks default to SUCCESS) or implements
the same methods. Raising :class:`HardwareError` (or returning ``Return.ERROR``) from read or
write leads to on_error; the controller manager then deactivates the controllers using it,
holds, and tries to bring the hardware back.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from plem_runtime.plan import HardwarePlan, JointPlan
from plem_runtime.errors import RuntimeFault


class CallbackReturn(enum.Enum):
    SUCCESS = "success"
    FAILURE = "failure"
    ERROR = "error"


class Return(enum.Enum):
    OK = "ok"
    ERROR = "error"


class HardwareState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"
    ERROR = "error"


class HardwareError(RuntimeFault):
    """Raised by a plugin's read or write when the hardware fails."""


@dataclass
class HardwareInfo:
    """What on_init gets: the <ros2_control> block, parsed from the URDF."""

    name: str
    plugin: str
    params: dict[str, str]
    joints: list  # plem_runtime.plan.InterfacePlan
    robot_name: str
    limits: dict[str, JointPlan] = field(default_factory=dict)

    @classmethod
    def from_plan(cls, hw: HardwarePlan, robot: str, joints: list[JointPlan]) -> "HardwareInfo":
        return cls(name=hw.name, plugin=hw.plugin, params=dict(hw.params),
                   joints=list(hw.joints), robot_name=robot,
                   limits={j.name: j for j in joints})


class SystemInterface:
    """Base class with the ros2_control lifecycle; every callback succeeds by default."""

    def __init__(self) -> None:
        self.info: HardwareInfo | None = None
        self.state: dict[str, float] = {}
        self.command: dict[str, float] = {}

    def on_init(self, info: HardwareInfo) -> CallbackReturn:
        self.info = info
        for j in info.joints:
            for itf in j.state_interfaces:
                self.state[f"{j.name}/{itf}"] = j.initial_values.get(itf, 0.0)
            for itf in j.command_interfaces:
                self.command[f"{j.name}/{itf}"] = math.nan
        return CallbackReturn.SUCCESS

    def on_configure(self, previous_state: HardwareState) -> CallbackReturn:
        return CallbackReturn.SUCCESS

    def on_cleanup(self, previous_state: HardwareState) -> CallbackReturn:
        return CallbackReturn.SUCCESS

    def on_activate(self, previous_state: HardwareState) -> CallbackReturn:
        return CallbackReturn.SUCCESS

    def on_deactivate(self, previous_state: HardwareState) -> CallbackReturn:
        return CallbackReturn.SUCCESS

    def on_shutdown(self, previous_state: HardwareState) -> CallbackReturn:
        return CallbackReturn.SUCCESS

    def on_error(self, previous_state: HardwareState) -> CallbackReturn:
        return CallbackReturn.SUCCESS

    def read(self, time: float, period: float) -> Return:
        return Return.OK

    def write(self, time: float, period: float) -> Return:
        return Return.OK

    def accepting_commands(self) -> tuple[bool, str]:
        """Whether commands written now take effect (a robot in BRAKED mode: no)."""
        return True, ""
