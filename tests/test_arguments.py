"""plem-launch's arguments (plem_runtime.launch.arguments): each is one declaration, and
every piece made from it follows: its field of LaunchArgs and of Bringup, its line of
--help, its row of the README, its check, and the component parameter it sets."""

import dataclasses
import subprocess
import sys

import pytest

from conftest import ROOT, clean_env
from plem_runtime.errors import ConfigError, UsageError
from plem_runtime.launch import Bringup
from plem_runtime.launch import arguments as a
from plem_runtime.launch.bringups import integrated, registry
from plem_runtime.launch.restart_policy import RestartPolicy

README = (ROOT / "README.md").read_text()

#: Per value type: a text it takes, the value that text is, and a text it refuses (None:
#: every text is one). A declaration of a new type needs its line here.
SAMPLES = {
    a.TEXT: ("x", "x", None),
    a.PATH: ("robot.urdf", "robot.urdf", None),
    a.KEY_CHUNK: ("my_robot", "my_robot", "a/b"),
    a.ENDPOINTS: ("tcp/127.0.0.1:1, tcp/127.0.0.1:2", ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"],
                  None),
    a.HERTZ: ("500", 500.0, "0"),
    a.FRAME_RATE: ("30", 30.0, "5000"),
    a.PORT: ("9091", 9091, "70000"),
    a.BOOL: ("true", True, "maybe"),
    a.NAMES: (" scene ", ["scene"], "a/b"),
    a.SIZE: ("640X480", "640x480", "224"),
}


def sample(arg: a.Argument):
    """(good text, its value, bad text) for ``arg``: its choices', else its type's."""
    if arg.choices:
        return arg.choices[-1].upper(), arg.choices[-1], "nonsense"
    text, value, bad = SAMPLES[arg.type]
    if arg.type is a.BOOL and arg.default is True:
        return "off", False, bad
    return text, value, bad


def base() -> "a.LaunchArgs":
    return a.LaunchArgs(components=registry())


def through_a_bringup(**keywords) -> "a.LaunchArgs":
    return a.from_bringup(Bringup(**keywords), registry())


DECLARED = list(a.DECLARED.values())


@pytest.mark.parametrize("arg", DECLARED, ids=lambda arg: arg.name)
def test_every_declaration_has_all_its_pieces(arg):
    from plem_runtime.cli.launch_run import usage

    help_line = next(ln for ln in usage().splitlines() if ln.startswith(f"  {arg.name}:= "))
    assert arg.help in help_line
    assert f"| `{arg.name}:=` |" in README, "run: python tests/update_readme.py"
    text, value, bad = sample(arg)
    # the command line sets its LaunchArgs field, which starts at its default
    assert getattr(base(), arg.field_name) == (arg.default if not arg.alias_of else
                                          a.DECLARED[arg.field_name].default)
    assert getattr(a.parse([f"{arg.name}:={text}"], base()), arg.field_name) == value
    # a launch file gives it as a keyword (an older name: as text in arguments=)
    if arg.alias_of:
        assert arg.name not in {f.name for f in dataclasses.fields(Bringup)}
        got = through_a_bringup(arguments={arg.name: text})
    else:
        assert getattr(Bringup(), arg.name) == arg.default
        got = through_a_bringup(**{arg.name: value})
    assert getattr(got, arg.field_name) == value
    if bad is not None:  # its check, on the command line and in a launch file alike
        for attempt in (lambda: a.parse([f"{arg.name}:={bad}"], base()),
                        lambda: through_a_bringup(arguments={arg.name: bad})):
            with pytest.raises(UsageError) as caught:
                attempt()
            error = caught.value
            assert f"{arg.name}:={bad}" in error.title and error.what and error.how


def test_no_field_without_its_declaration():
    """LaunchArgs and Bringup have a field per declaration, and only their own besides."""
    names = {arg.name for arg in a.FIELDS}
    launch_args = {f.name for f in dataclasses.fields(a.LaunchArgs)}
    bringup = {f.name for f in dataclasses.fields(Bringup)}
    assert launch_args - names == {"components", "switches", "parameters", "restart",
                                   "given", "requires", "bringup"}
    assert bringup - names == {"switches", "parameters", "restart", "arguments", "requires",
                               "components", "on_ready", "source"}
    assert names <= launch_args and names <= bringup


def test_an_argument_sets_the_component_parameter_it_declares():
    from plem_runtime.launch.resolve import resolve

    fed = [arg for arg in DECLARED if arg.feeds]
    assert {arg.name for arg in fed} >= {"rate", "bridge_port", "ai_port"}
    # (simulator:=mujoco: cameras:= starts the camera, which renders the physics model)
    args = a.parse([f"{arg.name}:={sample(arg)[0]}" for arg in fed] + ["simulator:=mujoco"],
                   a.from_bringup(integrated(), registry()))
    plan = resolve(args, create_folder=False).plan
    for arg in fed:
        component, parameter = arg.feeds
        assert plan.components[component].params[parameter] == sample(arg)[1], arg.name


def test_a_shown_default_is_the_components_own():
    """--help and the README say a fed argument's default: it is its parameter's."""
    from nodes.ai_server import AiServerParams
    from nodes.bridge import BridgeParams
    from nodes.camera import Params as CameraParams
    from plem_runtime.bus.session import DEFAULT_ROUTER
    from plem_runtime.rt.driver_config import RtDriverConfig

    configs = {"rt_driver": RtDriverConfig, "bridge": BridgeParams,
               "ai_server": AiServerParams, "camera": CameraParams}
    for arg in DECLARED:
        if arg.feeds:
            component, parameter = arg.feeds
            default = getattr(configs[component](), parameter)
            shown = f"{default:g}" if isinstance(default, float) else \
                ",".join(default) if isinstance(default, list) else str(default)
            assert arg.shown_default == shown, arg.name
    assert a.DECLARED["zenoh_listen"].shown_default == DEFAULT_ROUTER


def test_bringup_is_a_frozen_dataclass_with_its_keywords():
    b = Bringup("x_description", "x", ai_server=False, rate=500,
                zenoh_connect=["tcp/127.0.0.1:1"], parameters={"bridge": {"port": 1}})
    assert dataclasses.is_dataclass(b)
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.rate = 250
    assert (b.description_package, b.robot_name, b.rate, b.ai_server) == \
        ("x_description", "x", 500, False)
    assert dataclasses.replace(b, rate=250).rate == 250
    assert b.replace(planner=False).switches == {"ai_server": False, "planner": False}
    assert b.arguments_as_given() == {"description_package": "x_description",
                                      "robot_name": "x", "zenoh_connect": "tcp/127.0.0.1:1",
                                      "rate": "500", "ai_server": "false"}
    # a keyword and arguments= naming one argument twice: refused; replace() lets the
    # newer form win
    with pytest.raises(TypeError, match="two values for rate"):
        Bringup(rate=500, arguments={"rate": "250"})
    assert b.replace(arguments={"rate": "250"}).arguments_as_given()["rate"] == "250"
    assert b.replace(arguments={"rate": "250"}).replace(rate=100).arguments == {}
    # an older name is the same argument
    with pytest.raises(TypeError, match="two values for use_mock_hardware"):
        Bringup(use_mock_hardware=True, arguments={"use_fake_hardware": "false"})
    mock = Bringup(use_mock_hardware=True).replace(arguments={"use_fake_hardware": "false"})
    assert a.from_bringup(mock, registry()).use_mock_hardware is False


def test_the_command_line_wins_over_a_launch_files_keyword():
    args = a.parse(["rate:=250"], through_a_bringup(rate=500, log_level="debug"))
    assert (args.rate, args.log_level) == (250.0, "debug")
    assert args.given == {"rate"}


def test_the_registry_keeps_restart_policys_defaults():
    """RestartPolicy's defaults are the only copy of the restart numbers: the registry's
    entries say none, and every component's plan has them whole."""
    from plem_runtime.launch.resolve import resolve

    assert all(c.restart == {} for c in registry())
    plan = resolve(a.from_bringup(integrated(), registry()), create_folder=False).plan
    for component in plan.components.values():
        assert component.restart == dataclasses.asdict(RestartPolicy()), component.name


def test_a_bad_restart_policy_stops_the_launch_before_anything_starts(tmp_path):
    """It was found only once the supervisor built the policies: --print passed it."""
    from plem_runtime.launch.resolve import resolve

    bringup = Bringup(restart={"bridge": {"retries": 3}})
    with pytest.raises(ConfigError, match="Unknown restart policy key 'retries'"):
        resolve(a.from_bringup(bringup, registry()), create_folder=False)
    launch_file = tmp_path / "bad.launch.py"
    launch_file.write_text("from plem_runtime.launch import Bringup\n\n\n"
                           "def generate_bringup():\n"
                           "    return Bringup(restart={'bridge': {'mode': 'sometimes'}})\n")
    proc = subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", "--print",
                           str(launch_file)], capture_output=True, text=True,
                          env=clean_env(), timeout=120)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "Unknown restart mode 'sometimes'" in proc.stderr and "HOW:" in proc.stderr
