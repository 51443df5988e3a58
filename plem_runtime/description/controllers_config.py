"""``config/controllers.yaml`` in the ros2_control format: read, check, and generate.

Both layouts ros2_control has used are read: a controller's ``type`` under
``controller_manager.ros__parameters.<name>`` (Humble) or under
``<name>.ros__parameters.type`` (Jazzy). Parameters come from ``<name>.ros__parameters``.

Joint trajectory controller parameters follow ros2_controllers: ``joints``,
``command_interfaces``, ``state_interfaces``, ``allow_partial_joints_goal``,
``open_loop_control``, ``allow_nonzero_velocity_at_trajectory_end`` and ``constraints``
(``stopped_velocity_tolerance``, ``goal_time`` where 0 means no limit, and per joint
``<joint>: {trajectory: .., goal: ..}`` position tolerances, 0 meaning unchecked).

The controller manager's own parameters follow ros2_control_node: ``update_rate``,
``thread_priority`` (SCHED_FIFO priority of the loop, 50 by default as in ros2_control, below
the RT driver's 80; 0 keeps SCHED_OTHER), ``lock_memory`` (mlockall, off by default) and
``cpu_affinity`` (a CPU or a list of CPUs; by default any).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import yaml

from plem_runtime import key_chunks
from plem_runtime.description.findings import Finding, finding, listed
from plem_runtime.description.urdf_model import RobotModel
from plem_runtime.description.yamlio import LineMap, YamlLoadError, load_file, loads
from plem_runtime.errors import ConfigError

JTC_TYPE = "joint_trajectory_controller/JointTrajectoryController"
#: Controller types whose job another component already does.
COVERED_TYPES = {
    "joint_state_broadcaster/JointStateBroadcaster":
        "the RT driver publishes plem/<robot>/joint_states",
}
RUNNABLE_TYPES = {JTC_TYPE}
DEFAULT_UPDATE_RATE = 1000
DEFAULT_THREAD_PRIORITY = 50  # ros2_control_node's default
DEFAULT_CONTROLLER = "arm_controller"
#: rad/s, ros2_control's default stopped_velocity_tolerance; also the RT driver's "stopped"
#: (plem_runtime.rt.modes.STOPPED_VELOCITY), so a goal that ends counts as stopped for both.
DEFAULT_STOPPED_VELOCITY_TOLERANCE = 0.01
#: Default per-joint path tolerance written into a generated controllers.yaml (rad or m).
DEFAULT_TRAJECTORY_TOLERANCE = 0.1
#: Default per-joint goal tolerance written into a generated controllers.yaml (rad or m).
DEFAULT_GOAL_TOLERANCE = 0.01


class JointTolerance(msgspec.Struct, frozen=True, kw_only=True):
    """Position tolerances of one joint; 0 disables the check (ros2_controllers)."""

    trajectory: float = 0.0  # rad or m, along the path
    goal: float = 0.0  # rad or m, at the end


class Constraints(msgspec.Struct, frozen=True, kw_only=True):
    stopped_velocity_tolerance: float = DEFAULT_STOPPED_VELOCITY_TOLERANCE  # rad/s at the end
    goal_time: float = 0.0  # s allowed after the trajectory's end; 0 = no limit
    joints: dict[str, JointTolerance] = {}


class ControllerConfig(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    type: str
    joints: tuple[str, ...] = ()
    command_interfaces: tuple[str, ...] = ("position",)
    state_interfaces: tuple[str, ...] = ("position", "velocity")
    allow_partial_joints_goal: bool = False
    open_loop_control: bool = False
    allow_nonzero_velocity_at_trajectory_end: bool = False
    constraints: Constraints = Constraints()


class ControllersConfig(msgspec.Struct, frozen=True, kw_only=True):
    update_rate: int = DEFAULT_UPDATE_RATE  # Hz of the controller manager's loop
    thread_priority: int = DEFAULT_THREAD_PRIORITY  # SCHED_FIFO for the loop; 0: SCHED_OTHER
    lock_memory: bool = False  # mlockall
    cpu_affinity: tuple[int, ...] = ()  # the CPUs of the loop; () is any
    controllers: dict[str, ControllerConfig] = {}


def _params(data: dict, name: str) -> dict:
    block = data.get(name)
    if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
        return block["ros__parameters"]
    return {}


def parse_controllers(data: Any, lines: LineMap, file: str
                      ) -> tuple[ControllersConfig | None, list[Finding]]:
    """Check a controllers.yaml document: the controller manager's section and settings,
    then each controller's type and parameters. None when the document has no controller
    manager section; bad settings fall back to their defaults, each a finding."""
    findings: list[Finding] = []

    def add(code: str, title: str, what: str, why: str, how: str, *path) -> None:
        findings.append(finding(code, title, what=what, why=why, how=how, file=file,
                                line=lines.line(*path) if path else None))

    if not isinstance(data, dict) or not isinstance(_params(data, "controller_manager"), dict):
        add("PLEM401", "controllers.yaml is not in the ros2_control format",
            "controller_manager: ros__parameters: update_rate: ..., and one "
            "<controller>: ros__parameters: block per controller",
            f"The document is {'empty' if data is None else type(data).__name__}",
            "See the spec's controllers.yaml example")
        return None, findings
    cm = _params(data, "controller_manager")
    if "controller_manager" not in data:
        add("PLEM401", "controllers.yaml has no controller_manager: section",
            "controller_manager: ros__parameters: update_rate: <Hz>",
            f"Top-level keys: {listed(map(str, data))}",
            "Add the controller_manager section")
        return None, findings
    settings = {s.key: _manager_setting(s, cm, add) for s in _MANAGER_SETTINGS}
    controllers = _controllers(data, _controller_types(data, cm, add), add)
    return ControllersConfig(update_rate=settings["update_rate"],
                             thread_priority=settings["thread_priority"],
                             lock_memory=settings["lock_memory"],
                             cpu_affinity=tuple(settings["cpu_affinity"]),
                             controllers=controllers), findings


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class _Setting:
    """One setting of ``controller_manager.ros__parameters``: its default, the test of a
    valid value, and the PLEM401 texts of an invalid one (its WHY is the value given)."""

    key: str
    default: Any
    valid: Callable[[Any], bool]  # of the value after ``normal``
    title: str
    what: str
    how: str
    normal: Callable[[Any], Any] | None = None  # the written form made the checked one


#: The controller manager's settings, as ros2_control_node reads them.
_MANAGER_SETTINGS = (
    _Setting("update_rate", DEFAULT_UPDATE_RATE, lambda v: _is_int(v) and v > 0,
             "update_rate is not a positive integer",
             "update_rate: <Hz>, an integer above 0", "Set update_rate, e.g. 1000"),
    _Setting("thread_priority", DEFAULT_THREAD_PRIORITY,
             lambda v: _is_int(v) and 0 <= v <= 99,
             "thread_priority is not an integer from 0 to 99",
             "thread_priority: <SCHED_FIFO priority>, 0 to 99 (0 keeps SCHED_OTHER)",
             "Set thread_priority, e.g. 50 (ros2_control's)"),
    _Setting("lock_memory", False, lambda v: isinstance(v, bool),
             "lock_memory is not true or false", "lock_memory: true|false",
             "Set lock_memory to true or false"),
    _Setting("cpu_affinity", (),
             lambda v: isinstance(v, (list, tuple)) and all(_is_int(c) and c >= 0 for c in v),
             "cpu_affinity is not a CPU number or a list of them",
             "cpu_affinity: <cpu> or [<cpu>, ...], numbers from 0",
             "Set cpu_affinity, e.g. 1 or [0, 1]",
             normal=lambda v: [v] if _is_int(v) else v),
)


def _manager_setting(setting: _Setting, cm: dict, add) -> Any:
    """A setting's value, or its default with a PLEM401 finding when the value is bad."""
    given = cm.get(setting.key, setting.default)
    value = setting.normal(given) if setting.normal else given
    if setting.valid(value):
        return value
    add("PLEM401", setting.title, setting.what, f"{setting.key}: {given!r}", setting.how,
        "controller_manager", "ros__parameters", setting.key)
    return setting.default


def _controller_types(data: dict, cm: dict, add) -> dict[str, tuple[str, tuple]]:
    """Each controller's type and where it is written, from either layout (PLEM401 for a
    controller with no type)."""
    types: dict[str, tuple[str, tuple]] = {}
    for key, value in cm.items():
        if isinstance(value, dict) and isinstance(value.get("type"), str):
            types[key] = (value["type"], ("controller_manager", "ros__parameters", key))
    for key in data:
        if key == "controller_manager":
            continue
        params = _params(data, key)
        if isinstance(params.get("type"), str):
            types[key] = (params["type"], (key, "ros__parameters", "type"))
        elif key not in types:
            add("PLEM401", f"Controller '{key}' has no type",
                "<controller>: ros__parameters: type: <package/Class>",
                f"No type for '{key}' in its ros__parameters or under controller_manager",
                f"Add `type: {JTC_TYPE}`", key)
    return types


def _controllers(data: dict, types: dict[str, tuple[str, tuple]], add
                 ) -> dict[str, ControllerConfig]:
    """The controllers this runtime runs (PLEM406 a name that is not a key chunk, PLEM404 a
    type it does not run; a type another component covers is skipped without a word)."""
    controllers: dict[str, ControllerConfig] = {}
    for name, (ctype, path) in types.items():
        params = _params(data, name)
        bad = key_chunks.problem(name if isinstance(name, str) else str(name))
        if bad is not None:
            # the {controller} of its goal keys: arm$x crash-looped the controller manager,
            # and * would have served the goals of every controller
            fixed = key_chunks.suggest(str(name)) or DEFAULT_CONTROLLER
            add("PLEM406", f"Controller name {str(name)!r:.120} is not a valid name",
                f"A controller name of {key_chunks.ALLOWED} (ROS2's rule for a node "
                "name): it is one chunk of the controller's Zenoh keys",
                bad,
                f"Rename the controller, for example {fixed}", *path[:1])
            continue
        if ctype not in RUNNABLE_TYPES:
            if ctype in COVERED_TYPES:
                continue
            add("PLEM404", f"Controller '{name}' has type {ctype}, which this runtime does "
                           "not run",
                f"Controller types this runtime runs: {', '.join(sorted(RUNNABLE_TYPES))}",
                f"type: {ctype}", "It is skipped at launch; use the joint trajectory "
                "controller, or remove it", *path)
            continue
        cfg = _jtc(name, ctype, params, add)
        if cfg is not None:
            controllers[name] = cfg
    return controllers


def _str_list(value: Any) -> tuple[str, ...] | None:
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    return None


def _number(value: Any) -> float | None:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and \
            math.isfinite(value) and value >= 0:
        return float(value)
    return None


#: The joint trajectory controller parameters this runtime implements.
JTC_PARAMETERS = {"type", "joints", "command_interfaces", "state_interfaces",
                  "allow_partial_joints_goal", "open_loop_control",
                  "allow_nonzero_velocity_at_trajectory_end", "constraints"}
#: Why a known ros2_controllers parameter is not needed here.
JTC_NOT_NEEDED = {
    "angle_wraparound": "continuous joints are wrapped the short way from the URDF joint "
                        "type, as ros2_controllers does since Jazzy (which removed this "
                        "parameter)",
}


def _jtc(name: str, ctype: str, params: dict, add) -> ControllerConfig | None:
    base = (name, "ros__parameters")
    for key in params:
        if key in JTC_PARAMETERS:
            continue
        why = JTC_NOT_NEEDED.get(str(key), "this runtime's joint trajectory controller does "
                                           "not implement it")
        add("PLEM405", f"Controller '{name}': parameter '{key}' is ignored",
            f"Parameters this runtime implements: {', '.join(sorted(JTC_PARAMETERS))}",
            f"'{key}' is ignored: {why}",
            f"Remove '{key}', or check that the behaviour above is what you need",
            *base, key)
    lists = {}
    for key, default in (("joints", None), ("command_interfaces", ("position",)),
                         ("state_interfaces", ("position", "velocity"))):
        if key not in params:
            if default is None:
                add("PLEM401", f"Controller '{name}' has no joints",
                    "joints: a list of joint names", "No joints: key",
                    "List the joints it controls", *base)
                return None
            lists[key] = default
            continue
        value = _str_list(params[key])
        if value is None or not value:
            add("PLEM401", f"{key} of controller '{name}' is not a list of names",
                f"{key}: [name, ...]", f"{key}: {params[key]!r}", "Give a list of strings",
                *base, key)
            return None
        lists[key] = value
    flags = {}
    for key in ("allow_partial_joints_goal", "open_loop_control",
                "allow_nonzero_velocity_at_trajectory_end"):
        value = params.get(key, False)
        if not isinstance(value, bool):
            add("PLEM401", f"{key} of controller '{name}' is not true or false",
                f"{key}: true|false", f"{key}: {value!r}", "Use true or false", *base, key)
            value = False
        flags[key] = value
    raw = params.get("constraints", {}) or {}
    if not isinstance(raw, dict):
        add("PLEM401", f"constraints of controller '{name}' is not a mapping",
            "constraints: {stopped_velocity_tolerance: .., goal_time: .., <joint>: ..}",
            f"constraints: {raw!r}", "Give constraints as a mapping", *base, "constraints")
        raw = {}
    svt = _number(raw.get("stopped_velocity_tolerance", DEFAULT_STOPPED_VELOCITY_TOLERANCE))
    goal_time = _number(raw.get("goal_time", 0.0))
    for key, value in (("stopped_velocity_tolerance", svt), ("goal_time", goal_time)):
        if value is None:
            add("PLEM401", f"constraints.{key} of controller '{name}' is not a number >= 0",
                f"{key}: a number >= 0", f"{key}: {raw.get(key)!r}", "Fix the value",
                *base, "constraints", key)
    joint_tols: dict[str, JointTolerance] = {}
    for joint in lists["joints"]:
        tol = raw.get(joint)
        if tol is None:
            continue
        if not isinstance(tol, dict):
            add("PLEM401", f"constraints.{joint} of controller '{name}' is not a mapping",
                "<joint>: {trajectory: <rad>, goal: <rad>}", f"{tol!r}", "Fix the value",
                *base, "constraints", joint)
            continue
        tr, gl = _number(tol.get("trajectory", 0.0)), _number(tol.get("goal", 0.0))
        if tr is None or gl is None:
            add("PLEM401", f"constraints.{joint} of controller '{name}' has a bad tolerance",
                "trajectory and goal tolerances are numbers >= 0 (0 = unchecked)",
                f"{tol!r}", "Fix the values", *base, "constraints", joint)
            continue
        joint_tols[joint] = JointTolerance(trajectory=tr, goal=gl)
    return ControllerConfig(
        name=name, type=ctype, joints=lists["joints"],
        command_interfaces=lists["command_interfaces"],
        state_interfaces=lists["state_interfaces"],
        constraints=Constraints(
            stopped_velocity_tolerance=svt if svt is not None
            else DEFAULT_STOPPED_VELOCITY_TOLERANCE,
            goal_time=goal_time if goal_time is not None else 0.0, joints=joint_tols),
        **flags,
    )


def check_against_model(config: ControllersConfig, model: RobotModel, lines: LineMap,
                        file: str) -> list[Finding]:
    """Controller joints exist in the URDF; their interfaces are offered by ros2_control."""
    findings = []
    for ctrl in config.controllers.values():
        for joint in ctrl.joints:
            if joint not in model.joints:
                findings.append(finding(
                    "PLEM402", f"Controller '{ctrl.name}' names joint '{joint}', which is not "
                               "in the URDF",
                    what="All controller joints exist in the URDF",
                    why=f"URDF actuated joints: {listed(model.actuated)}",
                    how="Fix the joint name in controllers.yaml", file=file,
                    line=lines.line(ctrl.name, "ros__parameters", "joints")))
                continue
            rc = model.ros2_control_joint(joint)
            if rc is None:
                continue  # reported by the ros2_control checks
            for kind, wanted, offered in (
                    ("command", ctrl.command_interfaces, rc.command_names()),
                    ("state", ctrl.state_interfaces, rc.state_names())):
                for itf in wanted:
                    if itf not in offered:
                        findings.append(finding(
                            "PLEM403", f"Controller '{ctrl.name}' uses {kind} interface "
                                       f"'{itf}' of joint '{joint}', which ros2_control does "
                                       "not offer",
                            what=f"{kind}_interfaces are among the joint's "
                                 f"<{kind}_interface> tags",
                            why=f"'{joint}' offers {kind} interfaces: "
                                f"{', '.join(offered) or 'none'}",
                            how=f"Add <{kind}_interface name=\"{itf}\"/> to the joint in the "
                                f"ros2_control xacro, or remove '{itf}' from the controller",
                            file=file,
                            line=lines.line(ctrl.name, "ros__parameters",
                                            f"{kind}_interfaces")))
    return findings


def load_controllers(path: Path, model: RobotModel | None, *, display: str | None = None
                     ) -> tuple[ControllersConfig | None, list[Finding]]:
    file = display or str(path)
    try:
        data, lines = load_file(path)
    except YamlLoadError as exc:
        return None, [finding(
            "PLEM401", "config/controllers.yaml is not valid YAML",
            what="A YAML file in the ros2_control format", why=str(exc),
            how="Fix the YAML, or delete the file to have it generated at launch",
            file=file, line=exc.line)]
    config, findings = parse_controllers(data, lines, file)
    if config is not None and model is not None:
        findings += check_against_model(config, model, lines, file)
    return config, findings


def generated_state_interfaces(model: RobotModel) -> list[str]:
    """The JTC's state interfaces for a generated controllers.yaml: position and velocity
    when every actuated joint's <ros2_control> entry offers velocity, else position alone
    (ros2_controllers accepts both; KUKA's block, for one, has no velocity state)."""
    for name in model.actuated:
        rc = model.ros2_control_joint(name)
        if rc is not None and "velocity" not in rc.state_names():
            return ["position"]
    return ["position", "velocity"]


def generate_controllers_yaml(joints: list[str],
                              state_interfaces: list[str] | None = None) -> str:
    """The controllers.yaml generated at launch when a package has none: one joint
    trajectory controller over every actuated joint, with default tolerances."""
    doc = {
        "controller_manager": {"ros__parameters": {"update_rate": DEFAULT_UPDATE_RATE}},
        DEFAULT_CONTROLLER: {"ros__parameters": {
            "type": JTC_TYPE,
            "joints": list(joints),
            "command_interfaces": ["position"],
            "state_interfaces": list(state_interfaces or ("position", "velocity")),
            "allow_partial_joints_goal": False,
            "open_loop_control": False,
            "allow_nonzero_velocity_at_trajectory_end": False,
            "constraints": {
                "stopped_velocity_tolerance": DEFAULT_STOPPED_VELOCITY_TOLERANCE,
                "goal_time": 0.0,
                **{j: {"trajectory": DEFAULT_TRAJECTORY_TOLERANCE,
                       "goal": DEFAULT_GOAL_TOLERANCE} for j in joints},
            },
        }},
    }
    header = ("# controllers.yaml: generated by plem-launch from joint_limits.yaml\n"
              "# (spec: config/controllers.yaml, auto-generated if missing).\n"
              "# Copy it into the package's config/ to keep and edit it.\n")
    return header + yaml.safe_dump(doc, sort_keys=False)


def load_controllers_config(plan) -> "ControllersConfig":
    """The controllers of a launch plan (its controllers.yaml, or the generated one); a
    ConfigError for the first error."""
    if plan.controllers_file:
        try:
            data, lines = load_file(plan.controllers_file)
        except YamlLoadError as exc:
            raise ConfigError(f"Cannot read {plan.controllers_file}", what="A controllers.yaml",
                              why=str(exc), how="Fix the YAML", file=plan.controllers_file,
                              line=exc.line) from None
        shown = plan.controllers_file
    else:
        data, lines = loads(generate_controllers_yaml([j.name for j in plan.joints]))
        shown = "generated controllers.yaml"
    config, findings = parse_controllers(data, lines, shown)
    errors = [f for f in findings if f.severity.value == "error"]
    if config is None or errors:
        f = errors[0]
        raise ConfigError(f.title, what=f.what, why=f.why, how=f.how, file=f.file, line=f.line,
                          code=f.code)
    return config
