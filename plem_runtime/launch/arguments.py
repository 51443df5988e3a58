"""``plem-launch`` arguments: the spec's Launch Argument Reference plus the runtime's own,
parsed the ROS way (``name:=value``) into one typed :class:`LaunchArgs`.

Precedence: defaults < a launch file's Bringup < the command line.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from plem_runtime.errors import UsageError
from plem_runtime.launch.rosargs import parse_ros_args

#: name -> help. The spec's arguments first.
ARGUMENTS: dict[str, str] = {
    "description_package": "description package name or path (default wim_description)",
    "robot_name": "robot identifier for the key namespace (default: the package name "
                  "without _description)",
    "urdf_file": "URDF path override (default: auto-discovered)",
    "srdf_file": "SRDF path override (default: auto-discovered)",
    "robot_type": "legacy built-in robot: indy7_v2, indy12_v2, indyrp2, indyrp2_v2",
    "rt_driver": "true|false: start the RT driver (default true)",
    "controller_manager": "true|false: start the controller manager (default true)",
    "planner": "auto|true|false: start the planner (auto: only with an SRDF)",
    "bridge": "true|false: start the rosbridge gateway (default true)",
    "ai_server": "true|false: start the AI server (default true)",
    "zenoh_listen": "endpoint(s) of this host's router, comma-separated "
                    "(default tcp/127.0.0.1:7447)",
    "zenoh_connect": "endpoint(s) of another host's router to join, comma-separated",
    "zenoh_config": "a Zenoh JSON5 config file for the router",
    "zenoh_security": "a security profile folder (plem security init): TLS, mTLS and the "
                      "router's access control; components connect as the robot role",
    "rate": "RT loop rate in Hz (default 1000)",
    "bridge_host": "address the bridge binds (default 127.0.0.1; others need a token)",
    "bridge_port": "the bridge's port (default 9090)",
    "ai_host": "address the AI server's openpi port binds (default 127.0.0.1; others need "
               "an API key)",
    "ai_port": "the AI server's openpi port (default 8000)",
    "log_level": "debug|info|warning|error (default info)",
}

BOOL_COMPONENTS = ("rt_driver", "controller_manager", "bridge", "ai_server")


@dataclass
class LaunchArgs:
    description_package: str = "wim_description"
    robot_name: str | None = None
    urdf_file: str | None = None
    srdf_file: str | None = None
    robot_type: str | None = None
    rt_driver: bool = True
    controller_manager: bool = True
    planner: str = "auto"  # auto | true | false
    bridge: bool = True
    ai_server: bool = True
    zenoh_listen: list[str] = field(default_factory=list)
    zenoh_connect: list[str] = field(default_factory=list)
    zenoh_config: str | None = None
    zenoh_security: str | None = None
    rate: float | None = None
    bridge_host: str | None = None
    bridge_port: int | None = None
    ai_host: str | None = None
    ai_port: int | None = None
    log_level: str = "info"
    #: Per-component parameters and restart policies (from a launch file).
    parameters: dict[str, dict] = field(default_factory=dict)
    restart: dict[str, dict] = field(default_factory=dict)
    #: Which arguments were given explicitly (for the plan's "why").
    given: set[str] = field(default_factory=set)


def _bool(name: str, value: str) -> bool:
    v = value.strip().lower()
    if v in ("true", "1", "yes", "on"):
        return True
    if v in ("false", "0", "no", "off"):
        return False
    raise UsageError(f"plem-launch: {name}:={value} is not true or false",
                     what=f"{name}:=true or {name}:=false", why=f"Got '{value}'",
                     how=f"Use {name}:=true or {name}:=false")


def apply(args: LaunchArgs, values: dict[str, str]) -> LaunchArgs:
    """Apply ``name -> string`` values (already checked to be known names)."""
    for name, value in values.items():
        args.given.add(name)
        if name in BOOL_COMPONENTS:
            setattr(args, name, _bool(name, value))
        elif name == "planner":
            v = value.strip().lower()
            if v not in ("auto", "true", "false"):
                raise UsageError(f"plem-launch: planner:={value} is not auto, true or false",
                                 what="planner:=auto|true|false", why=f"Got '{value}'",
                                 how="auto starts the planner only when an SRDF exists")
            args.planner = v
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
        else:
            setattr(args, name, value or None)
    return args


def parse(tokens: list[str], base: LaunchArgs | None = None) -> LaunchArgs:
    values = parse_ros_args(tokens, ARGUMENTS, prog="plem-launch")
    return apply(base or LaunchArgs(), values)


def from_bringup(bringup) -> LaunchArgs:
    """The LaunchArgs a launch file's Bringup stands for."""
    args = LaunchArgs()
    apply(args, bringup.arguments())
    args.given = set()  # a launch file's values are defaults, not explicit arguments
    args.parameters = {k: dict(v) for k, v in bringup.parameters.items()}
    args.restart = {k: dict(v) for k, v in bringup.restart.items()}
    return args


def names() -> list[str]:
    return [f.name for f in fields(LaunchArgs)
            if f.name not in ("parameters", "restart", "given")]
