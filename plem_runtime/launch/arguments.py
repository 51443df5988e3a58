"""``plem-launch`` arguments: the spec's Launch Argument Reference plus the runtime's own,
each declared once (:class:`Argument`, as ros2/launch's ``DeclareLaunchArgument``), parsed
the ROS way (``name:=value``) into one typed :class:`LaunchArgs`.

A declaration says the argument's name, type, default, choices, help and the component
parameter it feeds. :class:`LaunchArgs`, ``plem-launch --help``, the keywords of
:class:`~plem_runtime.launch.launch_file.Bringup`, the checks of every value and the
README's argument table (:func:`markdown_table`) are made from the declarations, so adding
an argument is one more :class:`Argument` in :data:`PACKAGE_ARGUMENTS` or
:data:`RUNTIME_ARGUMENTS`.

Component switches (``rt_driver:=false``, ``planner:=auto``) come from the component
registry (``bringup/plem_launch.py``), so a new component type brings its own switch.

Precedence: the component's default < a launch file's Bringup < the command line.
"""

from __future__ import annotations

from dataclasses import dataclass, field, make_dataclass
from typing import TYPE_CHECKING, Any, Callable

from plem_runtime import key_chunks
from plem_runtime.errors import UsageError
from plem_runtime.launch.rosargs import parse_ros_args

if TYPE_CHECKING:
    from plem_runtime.launch.launch_file import Bringup, Component

_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def parse_bool(name: str, value: str) -> bool:
    v = value.strip().lower()
    if v in _TRUE or v in _FALSE:
        return v in _TRUE
    raise UsageError(f"{name}:={value} is not true or false",
                     what=f"{name}:=true or {name}:=false", why=f"Got '{value}'",
                     how=f"Use {name}:=true or {name}:=false")


def switch_value(value: bool | str) -> str:
    """A switch as plem-launch spells it: true, false or auto."""
    return str(value).lower() if isinstance(value, bool) else str(value)


# the value types: how an argument's text becomes its value, each with its own error ------

def _text(arg: Argument, value: str) -> str | None:
    """Any text (empty: not given); with choices, one of them, in any case."""
    if not arg.choices:
        return value or None
    v = value.strip().lower()
    if v not in arg.choices:
        raise UsageError(f"plem-launch: {arg.name}:={value} is unknown",
                         what=f"{arg.name}:={'|'.join(arg.choices)}", why=f"Got '{value}'",
                         how="Use one of them")
    return v


def _key_chunk(arg: Argument, value: str) -> str | None:
    # every key of the robot is plem/<robot_name>/..., and its segment plem_<name>
    # (robot_name:= with nothing after it keeps the default)
    if not value:
        return None
    return key_chunks.check(
        value, arg.name.replace("_", " "), arg=f"{arg.name}:=",
        how="Name the robot with letters, digits and '_' only, for example "
            f"{arg.name}:=" + (key_chunks.suggest(value) or "my_robot"))


def _endpoints(arg: Argument, value: str) -> list[str]:
    return [e.strip() for e in value.split(",") if e.strip()]


def _in_range(number: Callable[[str], float], low: float, high: float, noun: str,
              what: str) -> Callable[["Argument", str], Any]:
    """A number from ``low`` to ``high`` (``number``: int or float); else "is not <noun>"."""
    def parse(arg: Argument, value: str) -> Any:
        try:
            got = number(value)
        except ValueError:
            got = None
        if got is None or not low <= got <= high:
            raise UsageError(f"plem-launch: {arg.name}:={value} is not {noun}",
                             what=f"{arg.name}:={what}", why=f"Got '{value}'",
                             how=f"For example {arg.name}:={arg.example}")
        return got
    return parse


def _names(arg: Argument, value: str) -> list[str] | None:
    """Comma-separated names, each a key chunk (a camera's is its key segment:
    ``plem/<robot>/sensors/<camera>``); empty: not given."""
    names = [n.strip() for n in value.split(",") if n.strip()]
    for n in names:
        key_chunks.check(n, f"{arg.name} entry", arg=f"{arg.name}:=",
                         how=f"Name each with letters, digits and '_', for example "
                             f"{arg.name}:={arg.example or 'scene'}")
    if len(set(names)) != len(names):
        raise UsageError(f"plem-launch: {arg.name}:={value} names one twice",
                         what=f"{arg.name}:=<name>,<name> (each once)", why=f"Got '{value}'",
                         how=f"For example {arg.name}:={arg.example or 'scene'}")
    return names or None


#: the largest camera image side, in pixels (MuJoCo's offscreen buffer grows to it)
MAX_IMAGE_SIDE = 4096


def _size(arg: Argument, value: str) -> str | None:
    """An image size ``<width>x<height>`` in pixels; empty: not given."""
    if not value:
        return None
    w, sep, h = value.strip().lower().partition("x")
    if sep and w.isdigit() and h.isdigit() and 1 <= int(w) <= MAX_IMAGE_SIDE and \
            1 <= int(h) <= MAX_IMAGE_SIDE:
        return f"{int(w)}x{int(h)}"
    raise UsageError(f"plem-launch: {arg.name}:={value} is not an image size",
                     what=f"{arg.name}:=<width>x<height>, in pixels from 1 to {MAX_IMAGE_SIDE}",
                     why=f"Got '{value}'", how=f"For example {arg.name}:={arg.example}")


def _bool(arg: Argument, value: str) -> bool:
    return parse_bool(arg.name, value)


def _listed(value: Any) -> str:
    return value if isinstance(value, str) else ",".join(value)


@dataclass(frozen=True)
class ValueType:
    """What an argument's value is: its name in the README, how its text is read (raising
    the WHAT/WHY/HOW error of a bad value) and how a launch file's value is written as text.
    """

    name: str
    parse: Callable[["Argument", str], Any]
    #: The type of its LaunchArgs field.
    annotation: Any
    #: A launch file's value (Bringup(rate=500)) as the command line writes it (rate:=500).
    text: Callable[[Any], str] = str
    #: The values it takes, when they are few (shown in --help).
    choices: tuple[str, ...] = ()


TEXT = ValueType("text", _text, str | None)
PATH = ValueType("path", _text, str | None)
KEY_CHUNK = ValueType("name: letters, digits and _", _key_chunk, str | None)
ENDPOINTS = ValueType("endpoints, comma-separated", _endpoints, list[str], text=_listed)
HERTZ = ValueType("Hz, 1 to 10000",
                  _in_range(float, 1.0, 10000.0, "a rate in Hz", "<Hz>, from 1 to 10000"),
                  float | None)
#: A camera's frame rate: the camera node renders at most 1000 frames a second.
FRAME_RATE = ValueType("Hz, 1 to 1000",
                       _in_range(float, 1.0, 1000.0, "a frame rate in Hz",
                                 "<Hz>, from 1 to 1000"), float | None)
PORT = ValueType("port, 0 to 65535", _in_range(int, 0, 65535, "a port", "<0..65535>"),
                 int | None)
NAMES = ValueType("names, comma-separated", _names, list[str] | None, text=_listed)
SIZE = ValueType("WxH, pixels", _size, str | None)
BOOL = ValueType("true or false", _bool, bool, text=switch_value, choices=("true", "false"))


@dataclass(frozen=True)
class Argument:
    """One ``plem-launch`` argument, declared once: a field of :class:`LaunchArgs` and of
    ``Bringup``, a line of ``--help``, a row of the README's table, and the check of its
    value (its type's, or its choices)."""

    name: str
    #: One line for --help and the README (choices and default are added to it).
    help: str
    type: ValueType = TEXT
    #: The value when it is not given (a list type: an empty list).
    default: Any = None
    #: The only values it takes (lower case), for a text.
    choices: tuple[str, ...] = ()
    #: (component, parameter) it sets in the plan: ("bridge", "port"); None: the plan's own.
    feeds: tuple[str, str] | None = None
    #: The default as --help says it, when ``default`` is None because the component's own
    #: applies (its parameter's default) or the launch works it out ("auto-discovered").
    shown_default: str | None = None
    #: A good value, for the HOW of a bad one.
    example: str = ""
    #: Another argument this is an older name of (use_fake_hardware: use_mock_hardware).
    alias_of: str | None = None

    @property
    def field_name(self) -> str:
        """The LaunchArgs field it sets."""
        return self.alias_of or self.name

    def parse(self, value: str) -> Any:
        return self.type.parse(self, value)

    def shown_choices(self) -> tuple[str, ...]:
        return self.choices or self.type.choices

    def default_text(self) -> str | None:
        if self.shown_default is not None:
            return self.shown_default
        if self.default is None or self.default == [] or self.alias_of:
            return None
        return self.type.text(self.default)

    def help_text(self) -> str:
        """``true|false: <help> (default false)``, as --help shows it."""
        choices = self.shown_choices()
        default = self.default_text()
        return (f"{'|'.join(choices)}: " if choices else "") + self.help + \
            (f" (default {default})" if default is not None else "")


#: The description package's arguments (the spec's first).
PACKAGE_ARGUMENTS: tuple[Argument, ...] = (
    Argument("description_package", "description package name or path",
             default="wim_description"),
    Argument("robot_name", "robot identifier for the key namespace", type=KEY_CHUNK,
             shown_default="the package name without _description"),
    Argument("urdf_file", "URDF path override", type=PATH, shown_default="auto-discovered"),
    Argument("srdf_file", "SRDF path override", type=PATH, shown_default="auto-discovered"),
    Argument("robot_type", "legacy built-in robot: indy7_v2, indy12_v2, indyrp2, indyrp2_v2"),
)
#: The runtime's own: Zenoh, simulation, the components' ports, logging, start-up.
RUNTIME_ARGUMENTS: tuple[Argument, ...] = (
    Argument("zenoh_listen", "endpoint(s) of this host's router, comma-separated",
             type=ENDPOINTS, default=[], shown_default="tcp/127.0.0.1:7447"),
    Argument("zenoh_connect", "endpoint(s) of another host's router to join, comma-separated",
             type=ENDPOINTS, default=[]),
    Argument("zenoh_config", "a Zenoh JSON5 config file for the router", type=PATH),
    Argument("zenoh_security", "a security profile folder (plem security init): TLS, mTLS "
             "and the router's access control; components connect as the robot role",
             type=PATH),
    Argument("use_mock_hardware", "run the package in simulation, whatever plugin its "
             "<ros2_control> names: the RT driver's simulated arm stands in, logged as a "
             "WARNING and in the supervisor's status", type=BOOL, default=False),
    Argument("use_fake_hardware", "the older name of use_mock_hardware", type=BOOL,
             alias_of="use_mock_hardware"),
    Argument("simulator", "what the RT driver's simulated arm is: a kinematic servo, or "
             "MuJoCo physics made from the package's URDF (gravity, inertia, effort limits, "
             "contacts; needs the sim extra)", choices=("kinematic", "mujoco"),
             default="kinematic"),
    Argument("scene", "an MJCF world around the robot under simulator:=mujoco (a table, "
             "objects)", type=PATH, shown_default="a floor and a light"),
    Argument("cameras", "the simulated cameras to render under simulator:=mujoco: the "
             "default 'scene', a camera of the scene file, or one a launch file mounts on a "
             "link; giving it turns the camera component on", type=NAMES,
             feeds=("camera", "cameras"), shown_default="scene", example="scene,wrist"),
    Argument("camera_rate", "frames a second each camera renders", type=FRAME_RATE,
             feeds=("camera", "rate"), shown_default="10", example="10"),
    Argument("camera_size", "the camera images' size (openpi's input is 224x224)",
             type=SIZE, feeds=("camera", "size"), shown_default="224x224",
             example="224x224"),
    Argument("rate", "RT loop rate in Hz", type=HERTZ, feeds=("rt_driver", "rate"),
             shown_default="1000", example="500"),
    Argument("bridge_host", "address the bridge binds; beyond loopback it needs a token",
             feeds=("bridge", "host"), shown_default="127.0.0.1"),
    Argument("bridge_port", "the bridge's port", type=PORT, feeds=("bridge", "port"),
             shown_default="9090", example="9091"),
    Argument("ai_host", "address the AI server's openpi port binds; beyond loopback it "
             "needs an API key", feeds=("ai_server", "host"), shown_default="127.0.0.1"),
    Argument("ai_port", "the AI server's openpi port", type=PORT, feeds=("ai_server", "port"),
             shown_default="8000", example="8001"),
    Argument("log_level", "the components' log level",
             choices=("debug", "info", "warning", "error"), default="info"),
    Argument("start", "start every component at once, each waiting in its own process for "
             "what it needs, or one after another", choices=("parallel", "ordered"),
             default="parallel"),
    Argument("fork_server", "start the components from one process that has imported what "
             "they all need, each a fork of it, instead of each a fresh Python", type=BOOL,
             default=True),
)
#: Every declared argument, by name.
DECLARED: dict[str, Argument] = {a.name: a for a in (*PACKAGE_ARGUMENTS, *RUNTIME_ARGUMENTS)}
#: The arguments that are fields of LaunchArgs and keywords of Bringup (not older names).
FIELDS: tuple[Argument, ...] = tuple(a for a in DECLARED.values() if a.alias_of is None)
#: The simulation switch, under UR's name and the older one.
MOCK_SWITCHES = tuple(a.name for a in DECLARED.values()
                      if a.field_name == "use_mock_hardware")


def argument_field(arg: Argument):
    """The dataclass field of a declared argument (LaunchArgs' and Bringup's)."""
    if isinstance(arg.default, list):
        return arg.name, arg.type.annotation, field(default_factory=list)
    return arg.name, arg.type.annotation, field(default=arg.default)


# the command line ---------------------------------------------------------------------

def switch_help(component: Component) -> str:
    choices = "auto|true|false" if component.auto_when else "true|false"
    return f"{choices}: {component.summary} (default {switch_value(component.enabled)})"


def arguments_help(components: tuple[Component, ...]) -> dict[str, str]:
    """Every argument a launch with these components takes, name -> help."""
    return {**{a.name: a.help_text() for a in PACKAGE_ARGUMENTS},
            **{c.name: switch_help(c) for c in components},
            **{a.name: a.help_text() for a in RUNTIME_ARGUMENTS}}


def _switch_method(self, name: str) -> str:
    """The switch of component ``name``: given, else the component's default."""
    if name in self.switches:
        return self.switches[name]
    comp = next(c for c in self.components if c.name == name)
    return switch_value(comp.enabled)


#: What a launch is asked for: one field per declared argument, and these.
LaunchArgs = make_dataclass("LaunchArgs", [
    #: The component registry of this launch (the integrated launcher's, or a launch file's).
    ("components", tuple),
    *(argument_field(a) for a in FIELDS),
    #: Component switches given (component -> true | false | auto); the rest keep defaults.
    ("switches", dict, field(default_factory=dict)),
    #: Per-component parameters and restart policies (from a launch file).
    ("parameters", dict, field(default_factory=dict)),
    ("restart", dict, field(default_factory=dict)),
    #: Which arguments were given explicitly (for the plan's "why").
    ("given", set, field(default_factory=set)),
    #: Arguments the launch file requires on the command line (a profile's zenoh_connect).
    ("requires", tuple, field(default=())),
    #: The bringup file this launch runs (for --print and the plan).
    ("bringup", str | None, field(default=None)),
], namespace={"switch": _switch_method})
LaunchArgs.__module__ = __name__
LaunchArgs.__doc__ = ("What one launch is asked for: a field per declared argument (with "
                      "its default), the component switches, and a launch file's data.")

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
    """Apply ``name -> string`` values (already checked to be known names): a component's
    switch, or a declared argument, read and checked by its declaration."""
    components = {c.name: c for c in args.components}
    for name, value in values.items():
        args.given.add(name)
        if name in components:
            args.switches[name] = _switch(components[name], value)
        else:
            arg = DECLARED[name]
            setattr(args, arg.field_name, arg.parse(value))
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


def fed_parameters(component: Component, args: LaunchArgs) -> dict[str, Any]:
    """The parameters of ``component`` that arguments given to this launch set: the
    declarations that feed it, and its own ``Component.arguments``."""
    feeds = {a.name: a.feeds[1] for a in FIELDS if a.feeds and a.feeds[0] == component.name}
    feeds.update(component.arguments)
    return {param: getattr(args, name) for name, param in feeds.items()
            if getattr(args, name) is not None}


# the README ---------------------------------------------------------------------------

def _row(name: str, values: str, default: str | None, feeds: str, text: str) -> str:
    def cell(text: str) -> str:  # a | ends the cell, a <tag> would vanish
        return text.replace("|", "\\|").replace("<", "\\<")

    return (f"| `{name}:=` | {cell(values)} | {cell(default or '')} | {feeds} | "
            f"{cell(text)} |")


def _argument_row(a: Argument) -> str:
    values = ", ".join(a.shown_choices()) or a.type.name
    feeds = f"`{a.feeds[0]}.{a.feeds[1]}`" if a.feeds else ""
    text = a.help + (f" ({a.alias_of}:=)" if a.alias_of and a.alias_of not in a.help else "")
    return _row(a.name, values, a.default_text(), feeds, text)


def _switch_row(c: Component) -> str:
    values = "auto, true, false" if c.auto_when else "true, false"
    return _row(c.name, values, switch_value(c.enabled), "", c.summary)


def markdown_table(components: tuple[Component, ...]) -> str:
    """The README's argument table: every declared argument and every component's switch,
    in --help's order."""
    rows = ["| argument | values | default | sets (component.parameter) | what it does |",
            "|---|---|---|---|---|",
            *map(_argument_row, PACKAGE_ARGUMENTS), *map(_switch_row, components),
            *map(_argument_row, RUNTIME_ARGUMENTS)]
    return "\n".join(rows)
