"""``plem-launch`` arguments: the spec's Launch Argument Reference plus the runtime's own,
parsed the ROS way (``name:=value``) into one typed :class:`LaunchArgs`.

Component switches (``rt_driver:=false``, ``planner:=auto``) come from the component
registry (``bringup/plem_launch.py``), so a new component type brings its own switch.

Precedence: the component's default < a launch file's Bringup < the command line.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from plem_runtime import key_chunks
from plem_runtime.errors import UsageError
from plem_runtime.launch.launch_file import Bringup, Component, switch_value
from plem_runtime.launch.rosargs import parse_ros_args

#: name -> help, for the arguments that are not component switches. The spec's first.
PACKAGE_ARGUMENTS: dict[str, str] = {
    "description_package": "description package name or path (default wim_description)",
    "robot_name": "robot identifier for the key namespace (default: the package name "
                  "without _description)",
    "urdf_file": "URDF path override (default: auto-discovered)",
    "srdf_file": "SRDF path override (default: auto-discovered)",
    "robot_type": "legacy built-in robot: indy7_v2, indy12_v2, indyrp2, indyrp2_v2",
}
RUNTIME_ARGUMENTS: dict[str, str] = {
    "zenoh_listen": "endpoint(s) of this host's router, comma-separated "
                    "(default tcp/127.0.0.1:7447)",
    "zenoh_connect": "endpoint(s) of another host's router to join, comma-separated",
    "zenoh_config": "a Zenoh JSON5 config file for the router",
    "zenoh_security": "a security profile folder (plem security init): TLS, mTLS and the "
                      "router's access control; components connect as the robot role",
    "use_mock_hardware": "true|false: run the package in simulation, whatever plugin its "
                         "<ros2_control> names: the RT driver's simulated arm stands in "
                         "(default false; logged as a WARNING and in the supervisor's status)",
    "use_fake_hardware": "the older name of use_mock_hardware",
    "rate": "RT loop rate in Hz (default 1000)",
    "bridge_host": "address the bridge binds (default 127.0.0.1; others need a token)",
    "bridge_port": "the bridge's port (default 9090)",
    "ai_host": "address the AI server's openpi port binds (default 127.0.0.1; others need "
               "an API key)",
    "ai_port": "the AI server's openpi port (default 8000)",
    "log_level": "debug|info|warning|error (default info)",
    "start": "parallel|ordered: start every component at once, each waiting in its own "
             "process for what it needs, or one after another (default parallel)",
    "fork_server": "true|false: start the components from one process that has imported "
                   "what they all need, each a fork of it, instead of each a fresh Python "
                   "(default true)",
}


def switch_help(component: Component) -> str:
    choices = "auto|true|false" if component.auto_when else "true|false"
    return f"{choices}: {component.summary} (default {switch_value(component.enabled)})"


def arguments_help(components: tuple[Component, ...]) -> dict[str, str]:
    """Every argument a launch with these components takes, name -> help."""
    return {**PACKAGE_ARGUMENTS, **{c.name: switch_help(c) for c in components},
            **RUNTIME_ARGUMENTS}


@dataclass
class LaunchArgs:
    #: The component registry of this launch (the integrated launcher's, or a launch file's).
    components: tuple[Component, ...]
    description_package: str = "wim_description"
    robot_name: str | None = None
    urdf_file: str | None = None
    srdf_file: str | None = None
    robot_type: str | None = None
    #: Component switches given (component -> true | false | auto); the rest keep defaults.
    switches: dict[str, str] = field(default_factory=dict)
    zenoh_listen: list[str] = field(default_factory=list)
    zenoh_connect: list[str] = field(default_factory=list)
    zenoh_config: str | None = None
    zenoh_security: str | None = None
    #: use_mock_hardware:= (or use_fake_hardware:=): every <ros2_control> block runs on the
    #: RT driver's simulated arm.
    use_mock_hardware: bool = False
    rate: float | None = None
    bridge_host: str | None = None
    bridge_port: int | None = None
    ai_host: str | None = None
    ai_port: int | None = None
    log_level: str = "info"
    start: str = "parallel"
    #: fork_server:= (plem_runtime.launch.fork_server): components start as forks of a
    #: pre-imported process, not as fresh interpreters.
    fork_server: bool = True
    #: Per-component parameters and restart policies (from a launch file).
    parameters: dict[str, dict] = field(default_factory=dict)
    restart: dict[str, dict] = field(default_factory=dict)
    #: Which arguments were given explicitly (for the plan's "why").
    given: set[str] = field(default_factory=set)
    #: Arguments the launch file requires on the command line (a profile's zenoh_connect).
    requires: tuple[str, ...] = ()
    #: The bringup file this launch runs (for --print and the plan).
    bringup: str | None = None

    def switch(self, name: str) -> str:
        """The switch of component ``name``: given, else the component's default."""
        if name in self.switches:
            return self.switches[name]
        comp = next(c for c in self.components if c.name == name)
        return switch_value(comp.enabled)


_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")
#: The simulation switch, under UR's name and the older one.
MOCK_SWITCHES = ("use_mock_hardware", "use_fake_hardware")


def parse_bool(name: str, value: str) -> bool:
    v = value.strip().lower()
    if v in _TRUE or v in _FALSE:
        return v in _TRUE
    raise UsageError(f"{name}:={value} is not true or false",
                     what=f"{name}:=true or {name}:=false", why=f"Got '{value}'",
                     how=f"Use {name}:=true or {name}:=false")
#: What each auto condition means, for the messages.
AUTO_WHEN = {"srdf": "an SRDF exists",
             "rt_hardware": "a <ros2_control> block uses hardware/HardwareInterface"}


def _switch(component: Component, value: str) -> str:
    v = value.strip().lower()
    if v in _TRUE:
        return "true"
    if v in _FALSE:
        return "false"
    if v == "auto" and component.auto_when:
        return "auto"
    name = component.name
    if component.auto_when:
        raise UsageError(f"plem-launch: {name}:={value} is not auto, true or false",
                         what=f"{name}:=auto|true|false", why=f"Got '{value}'",
                         how=f"auto starts the {name} only when {AUTO_WHEN[component.auto_when]}")
    raise UsageError(f"plem-launch: {name}:={value} is not true or false",
                     what=f"{name}:=true or {name}:=false", why=f"Got '{value}'",
                     how=f"Use {name}:=true or {name}:=false")


def apply(args: LaunchArgs, values: dict[str, str]) -> LaunchArgs:
    """Apply ``name -> string`` values (already checked to be known names)."""
    components = {c.name: c for c in args.components}
    for name, value in values.items():
        args.given.add(name)
        if name in components:
            args.switches[name] = _switch(components[name], value)
        elif name in MOCK_SWITCHES:
            args.use_mock_hardware = parse_bool(name, value)
        elif name in ("zenoh_listen", "zenoh_connect"):
            setattr(args, name, [e.strip() for e in value.split(",") if e.strip()])
        elif name == "rate":
            try:
                rate = float(value)
            except ValueError:
                rate = -1.0
            if not 1.0 <= rate <= 10000.0:
                raise UsageError(f"plem-launch: rate:={value} is not a rate in Hz",
                                 what="rate:=<Hz>, from 1 to 10000", why=f"Got '{value}'",
                                 how="For example rate:=500")
            args.rate = rate
        elif name in ("bridge_port", "ai_port"):
            try:
                port = int(value)
            except ValueError:
                port = -1
            if not 0 <= port <= 65535:
                example = "bridge_port:=9091" if name == "bridge_port" else "ai_port:=8001"
                raise UsageError(f"plem-launch: {name}:={value} is not a port",
                                 what=f"{name}:=<0..65535>", why=f"Got '{value}'",
                                 how=f"For example {example}")
            setattr(args, name, port)
        elif name == "log_level":
            v = value.strip().lower()
            if v not in ("debug", "info", "warning", "error"):
                raise UsageError(f"plem-launch: log_level:={value} is unknown",
                                 what="log_level:=debug|info|warning|error",
                                 why=f"Got '{value}'", how="Use one of them")
            args.log_level = v
        elif name == "start":
            v = value.strip().lower()
            if v not in ("parallel", "ordered"):
                raise UsageError(f"plem-launch: start:={value} is unknown",
                                 what="start:=parallel|ordered", why=f"Got '{value}'",
                                 how="Use one of them")
            args.start = v
        elif name == "fork_server":
            args.fork_server = parse_bool(name, value)
        elif name == "robot_name":
            # every key of the robot is plem/<robot_name>/..., and its segment plem_<name>
            # (robot_name:= with nothing after it keeps the default, as before)
            args.robot_name = key_chunks.check(
                value, "robot name", arg="robot_name:=",
                how="Name the robot with letters, digits and '_' only, for example "
                    "robot_name:=" + (key_chunks.suggest(value) or "my_robot")) \
                if value else None
        else:
            setattr(args, name, value or None)
    return args


def parse(tokens: list[str], base: LaunchArgs) -> LaunchArgs:
    """Command-line ``name:=value`` tokens over ``base``; then the launch file's required
    arguments must all have been given."""
    values = parse_ros_args(tokens, arguments_help(base.components), prog="plem-launch")
    args = apply(base, values)
    missing = [name for name in args.requires if name not in values]
    if missing:
        shown = " ".join(f"{name}:=..." for name in missing)
        raise UsageError(f"plem-launch: {args.bringup} needs {shown}",
                         what=f"{', '.join(n + ':=' for n in missing)} on the command line",
                         why="The bringup requires it and has no value of its own",
                         how=f"For example: plem-launch ... {missing[0]}:="
                             + ("tcp/<robot-pc>:7447" if missing[0] == "zenoh_connect"
                                else "<value>"))
    return args


def from_bringup(bringup: Bringup, registry: tuple[Component, ...]) -> LaunchArgs:
    """The LaunchArgs a launch file's Bringup stands for (its values are defaults, not
    explicit arguments; its components, when it names none, are the registry)."""
    args = LaunchArgs(components=bringup.components or registry, bringup=bringup.source,
                      requires=bringup.requires)
    prog = f"launch file {bringup.source}" if bringup.source else "plem-launch"
    values = parse_ros_args([f"{k}:={v}" for k, v in bringup.arguments_as_given().items()],
                            arguments_help(args.components), prog=prog)
    apply(args, values)
    args.given = set()
    names = {c.name for c in args.components}
    for what, table in (("parameters", bringup.parameters), ("restart", bringup.restart)):
        for comp in table:
            if comp not in names:
                raise UsageError(f"{prog}: {what}= names no component '{comp}'",
                                 what=f"One of: {', '.join(sorted(names))}",
                                 why=f"'{comp}' is not a component of this bringup",
                                 how=f"Fix the {what}= entry")
    args.parameters = {k: dict(v) for k, v in bringup.parameters.items()}
    args.restart = {k: dict(v) for k, v in bringup.restart.items()}
    return args
