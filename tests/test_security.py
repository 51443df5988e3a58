"""The secure remote profile: `plem security init`, and `plem-launch zenoh_security:=` with
real processes. The router enforces the roles: a monitor watches, an operator commands, and
a party without the profile's certificate does not get in."""

import json
import stat
import time

import pytest

from plem_runtime.bus import keys
from plem_runtime.bus import security
from plem_runtime.client import RobotClient
from plem_runtime.errors import ZenohError
from conftest import Launch, free_port, run_plem, wait_for

ROBOT = "secbot"


def init(out, *args):
    return run_plem("security", "init", "--out", str(out), *args)


@pytest.fixture(scope="module")
def profile(tmp_path_factory):
    out = tmp_path_factory.mktemp("sec") / "profile"
    port = free_port()
    r = init(out, "--robot", ROBOT, "--host", "robot.example", "--host", "10.1.2.3",
             "--listen", f"tls/127.0.0.1:{port}")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def robot(profile, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("seclaunch")
    with Launch(tmp, f"robot_name:={ROBOT}", f"zenoh_security:={profile}", "bridge:=false",
                "ai_server:=false", listen=False) as launch:
        launch.ready(60)
        launch.endpoint = f"tls/127.0.0.1:{port(profile)}"
        yield launch
    assert launch.proc.returncode == 0, launch.text


def port(profile) -> str:
    return security.router_listen(profile)[0].rpartition(":")[2]


def client(profile, role):
    # the configs name the first --host (robot.example); tests reach the router on loopback
    return RobotClient(ROBOT, config=str(profile / f"{role}.json5"), timeout=3.0,
                       connect=[f"tls/localhost:{port(profile)}"])


# --- the profile -------------------------------------------------------------------------
def test_init_writes_certificates_and_configs(profile):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    for name in security.FILES + ("ca.key",):
        assert (profile / name).is_file(), name
    for secret in ("ca.key", "router.key", "router.json5", "robot.json5", "operator.json5",
                   "monitor.json5"):
        assert stat.S_IMODE((profile / secret).stat().st_mode) == 0o600, secret
    ca = x509.load_pem_x509_certificate((profile / "ca.pem").read_bytes())
    router = x509.load_pem_x509_certificate((profile / "router.pem").read_bytes())
    router.verify_directly_issued_by(ca)
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {"localhost", "robot.example"} <= set(sans.get_values_for_type(x509.DNSName))
    assert {"127.0.0.1", "10.1.2.3"} <= {str(ip) for ip in
                                          sans.get_values_for_type(x509.IPAddress)}
    import base64

    for role in security.ROLES:
        text = (profile / f"{role}.json5").read_text()
        conf = json.loads(text[text.index("{"):])
        tls = conf["transport"]["link"]["tls"]
        assert conf["mode"] == "client" and conf["listen"]["endpoints"] == []
        assert tls["enable_mtls"] and tls["verify_name_on_connect"]
        assert not conf["scouting"]["multicast"]["enabled"]
        cert = x509.load_pem_x509_certificate(base64.b64decode(tls["connect_certificate_base64"]))
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
    assert json.loads((profile / "monitor.json5").read_text().split("\n", 3)[3])[
        "connect"]["endpoints"] == [f"tls/robot.example:{port(profile)}"]


def test_init_refuses_to_replace_a_profile_and_plain_listeners(profile, tmp_path):
    before = (profile / "ca.pem").read_bytes()
    r = init(profile)
    assert r.returncode == 2 and "already holds a security profile" in r.stderr
    assert "--force" in r.stderr and "Traceback" not in r.stderr
    assert (profile / "ca.pem").read_bytes() == before
    r = init(tmp_path / "p", "--listen", "tcp/127.0.0.1:7447")
    assert r.returncode == 2 and "not a TLS endpoint" in r.stderr
    assert not (tmp_path / "p").exists()


def test_rules_come_from_the_key_catalogue(monkeypatch):
    acl = security.access_control("r")
    assert acl["default_permission"] == "deny" and acl["enabled"]
    # subjects are certificate names only: no broad subject holds an allow
    assert all(set(s) == {"id", "cert_common_names"} for s in acl["subjects"])

    def exprs(role, message, flow):
        return {e for r in security.role_rules(role, "r")
                if message in r["messages"] and flow in r["flows"] for e in r["key_exprs"]}
    goal = security.key_expr(keys.FJT_GOAL, "r")
    mode = security.key_expr(keys.SET_MODE, "r")
    listing = security.key_expr(keys.LIST_CONTROLLERS, "r")
    assert goal == "plem/r/*/follow_joint_trajectory/goal"
    assert goal not in exprs("monitor", "query", "ingress")
    assert mode not in exprs("monitor", "query", "ingress")
    assert listing in exprs("monitor", "query", "ingress")
    assert {goal, mode, listing} <= exprs("operator", "query", "ingress")
    assert "plem/r/joint_states" in exprs("monitor", "put", "egress")
    assert "plem/r/joint_states" in exprs("monitor", "declare_subscriber", "ingress")
    assert "plem/r/alive/*/*" in exprs("monitor", "liveliness_token", "egress")
    assert "plem/r/alive/*/*" in exprs("robot", "liveliness_token", "ingress")
    # nobody but the robot may publish state or serve
    assert not exprs("monitor", "put", "ingress") and not exprs("operator", "put", "ingress")
    everything = {security.key_expr(s, "r") for s in keys.CATALOGUE}
    assert everything <= exprs("robot", "put", "ingress")
    # a key added to the catalogue gets its rules without anyone writing them
    new = keys.KeySpec("plem/{robot}/new/thing", "query", None, role="command")
    monkeypatch.setattr(keys, "CATALOGUE", keys.CATALOGUE + (new,))
    assert "plem/r/new/thing" in exprs("operator", "query", "ingress")
    assert "plem/r/new/thing" not in exprs("monitor", "query", "ingress")


# --- enforced by the router --------------------------------------------------------------
def test_a_monitor_watches_but_cannot_command(robot, profile):
    with client(profile, "monitor") as mon:
        js = mon.joint_state()
        assert len(js.position) == 6
        assert [c.name for c in mon.list_controllers()] == ["arm_controller"]
        with pytest.raises(ZenohError) as err:
            mon.set_mode("TRAJECTORY")
        assert "denied, or no such service" in str(err.value)
        assert mon.robot_state().mode.value == "BRAKED"
        with client(profile, "operator") as op:
            assert op.set_mode("TRAJECTORY").accepted
            wait_for(lambda: mon.robot_state().accepting_commands, what="TRAJECTORY")
            with pytest.raises(ZenohError) as err:
                mon.move_to([p + 0.1 for p in js.position])
            assert "denied, or no such service" in str(err.value)
            # an operator moves the arm
            goal = op.move_to([p + 0.1 for p in js.position])
            assert goal.result(timeout=15).error_code == 0
            # the monitor reads the arm at the goal (a sample after the result: the one
            # cached from before it may be a millisecond short of the end)
            wait_for(lambda: abs(mon.joint_state(newer_than=time.time()).position[0]
                                 - js.position[0] - 0.1) < 1e-3, what="the arm at the goal")
    # what the monitor sent never reached the robot: one mode change, one move, both the
    # operator's
    mode_lines = [ln for ln in robot.output if "[rt_driver]" in ln and
                  ("INFO: mode " in ln or "refused mode" in ln)]
    assert len(mode_lines) == 1 and "BRAKED -> TRAJECTORY" in mode_lines[0], mode_lines
    moves = [ln for ln in robot.output if "[controller_manager]" in ln and "move_to" in ln]
    assert len(moves) == 1, moves


def test_tokens_and_the_monitor_snapshot_through_the_acl(robot, profile):
    here = ["--connect", f"tls/localhost:{port(profile)}"]
    r = run_plem("monitor", "--once", "--json", "--config", str(profile / "monitor.json5"),
                 *here)
    assert r.returncode == 0, r.stderr
    snap = json.loads(r.stdout)
    assert snap["robot"] == ROBOT and snap["connected"]
    alive = {c["name"] for c in snap["components"] if c["alive"]}
    assert {"rt_driver", "controller_manager", "planner"} <= alive
    assert len(snap["joints"]) == 6 and snap["rt"]["rate_hz"] == 1000.0
    assert snap["supervisor"]["ready"]
    r = run_plem("list", "--config", str(profile / "monitor.json5"), *here)
    assert r.returncode == 0 and r.stdout.startswith(ROBOT), r.stdout + r.stderr


def _open(config, connect):
    from plem_runtime.bus.session import open_session

    return open_session("client", connect=connect, user_config=config)


def test_outsiders_are_refused(robot, profile, tmp_path):
    endpoint = f"tls/127.0.0.1:{port(profile)}"
    # a certificate from another CA
    other = tmp_path / "other"
    assert init(other, "--robot", ROBOT).returncode == 0
    with pytest.raises(ZenohError):
        _open(other / "operator.json5", [endpoint])
    # no certificate: the right CA, but nothing to present
    text = (profile / "operator.json5").read_text()
    conf = json.loads(text[text.index("{"):])
    tls = conf["transport"]["link"]["tls"]
    del tls["connect_private_key_base64"], tls["connect_certificate_base64"]
    tls["enable_mtls"] = False
    nocert = tmp_path / "nocert.json5"
    nocert.write_text(json.dumps(conf))
    with pytest.raises(ZenohError):
        _open(nocert, [endpoint])
    # plain tcp to the TLS port
    with pytest.raises(ZenohError):
        _open(None, [f"tcp/127.0.0.1:{port(profile)}"])
    # and the robot is still fine for its own
    with client(profile, "monitor") as mon:
        assert len(mon.joint_state().position) == 6


# --- plem-launch's checks ----------------------------------------------------------------
def run_launch(*args):
    import subprocess
    import sys

    from conftest import clean_env

    return subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", *args],
                          capture_output=True, text=True, timeout=60, env=clean_env())


def test_launch_checks_the_profile(profile, tmp_path):
    r = run_launch("--print", f"zenoh_security:={tmp_path}")
    assert r.returncode == 2 and "is not a security profile" in r.stderr
    assert "plem security init" in r.stderr and "Traceback" not in r.stderr
    r = run_launch("--print", f"zenoh_security:={profile}", "zenoh_config:=x.json5")
    assert r.returncode == 2 and "both given" in r.stderr
    r = run_launch("--print", f"zenoh_security:={profile}", "zenoh_listen:=tcp/0.0.0.0:7447")
    assert r.returncode == 2 and "TLS only" in r.stderr
    r = run_launch("--print", f"zenoh_security:={profile}")
    assert r.returncode == 0, r.stderr
    assert f"tls/127.0.0.1:{port(profile)}" in r.stdout and "TLS, mTLS, ACL" in r.stdout


def test_binding_beyond_loopback_without_the_profile_warns(profile):
    r = run_launch("--print", "zenoh_listen:=tcp/0.0.0.0:7447")  # --print: nothing binds
    assert r.returncode == 0, r.stderr
    assert "WARNING: the router listens on tcp/0.0.0.0:7447, beyond loopback, without the " \
        "security profile" in r.stdout + r.stderr
    r = run_launch("--print", "zenoh_listen:=tcp/127.0.0.1:7447")
    assert "beyond loopback" not in r.stdout + r.stderr
    r = run_launch("--print", f"zenoh_security:={profile}",
                   "zenoh_listen:=tls/0.0.0.0:7447")
    assert r.returncode == 0 and "beyond loopback" not in r.stdout + r.stderr


def test_only_an_operator_restarts_a_component(robot, profile):
    here = ["--connect", f"tls/localhost:{port(profile)}"]
    r = run_plem("restart", ROBOT, "planner", "--config", str(profile / "monitor.json5"),
                 *here)
    assert r.returncode != 0 and "denied, or no such service" in r.stderr
    assert "planner: running -> stopping" not in robot.text
    r = run_plem("restart", ROBOT, "planner", "--config", str(profile / "operator.json5"),
                 *here)
    assert r.returncode == 0, r.stderr
    wait_for(lambda: robot.text.count("planner: starting -> running") >= 2, timeout=30,
             what="the planner restarted")


def test_a_profile_from_an_older_version_is_caught_and_updated(tmp_path):
    out = tmp_path / "old"
    assert init(out, "--robot", "r").returncode == 0
    path = out / "router.json5"
    text = path.read_text()
    start = text.index("{")
    conf = json.loads(text[start:])
    # an older catalogue: the supervisor's restart key did not exist
    for rule in conf["access_control"]["rules"]:
        rule["key_exprs"] = [e for e in rule["key_exprs"] if "restart" not in e]
    path.write_text(text[:start] + json.dumps(conf, indent=2))
    certs = (out / "operator.json5").read_text()
    r = run_launch("--print", f"zenoh_security:={out}")
    assert r.returncode == 2 and "access rules of an older version" in r.stderr
    assert "plem/r/supervisor/restart" in r.stderr and "plem security update" in r.stderr
    r = run_plem("security", "update", "--out", str(out))
    assert r.returncode == 0 and "updated" in r.stdout, r.stderr
    assert run_launch("--print", f"zenoh_security:={out}").returncode == 0
    assert (out / "operator.json5").read_text() == certs  # the certificates are kept
    r = run_plem("security", "update", "--out", str(out))
    assert "the rules are current" in r.stdout


def test_an_unreadable_profile_is_a_user_error(tmp_path):
    out = tmp_path / "broken"
    assert init(out, "--robot", "r").returncode == 0
    (out / "router.json5").write_text("{ not json")
    for r in (run_launch("--print", f"zenoh_security:={out}"),
              run_plem("security", "update", "--out", str(out))):
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert "router.json5" in r.stderr and "--force" in r.stderr and "HOW:" in r.stderr
    assert (out / "router.json5").read_text() == "{ not json"  # nothing rewritten


HOOKED = '''
from plem_runtime.launch import Bringup

def on_ready(robot):
    robot.set_mode("TRAJECTORY")

def generate_bringup():
    return Bringup(description_package="testbot_description", bridge=False, ai_server=False,
                   planner="false", on_ready=on_ready)
'''


def test_a_launch_files_hook_runs_under_the_profile(tmp_path, make_pkg):
    """The on_ready hook talks to the robot as the components do: with the robot role."""
    pkg = make_pkg(files={"launch/bringup.launch.py": HOOKED})
    endpoint = f"tls/127.0.0.1:{free_port()}"
    profile = tmp_path / "anyrobot"  # rules for any robot: this one is not the module's
    assert init(profile, "--listen", endpoint).returncode == 0
    with Launch(tmp_path, "testbot_description", "bringup.launch.py",
                f"zenoh_security:={profile}", env={"PLEM_PACKAGE_PATH": str(pkg.parent)},
                listen=False) as launch:
        launch.ready(60)
        launch.wait_line("on_ready hook finished")
        assert "hook failed" not in launch.text
        with RobotClient("testbot", config=str(profile / "monitor.json5")) as mon:
            assert mon.robot_state().mode.value == "TRAJECTORY"


def test_init_into_a_place_it_cannot_write_is_an_error(tmp_path):
    (tmp_path / "file").write_text("")
    r = init(tmp_path / "file" / "profile")
    assert r.returncode != 0 and "Cannot write the profile" in r.stderr
    assert "Traceback" not in r.stderr and "Internal error" not in r.stderr


def test_one_loopback_test_built_on_addresses():
    """A prefix test took 127.example.com for loopback (and hid the security warning)."""
    from plem_runtime.bus.addresses import is_loopback_endpoint, is_loopback_host

    for host in ("127.0.0.1", "127.3.4.5", "::1", "[::1]", "localhost"):
        assert is_loopback_host(host), host
    for host in ("127.example.com", "10.0.0.1", "0.0.0.0", "", "robot-pc.invalid"):
        assert not is_loopback_host(host), host
    assert is_loopback_endpoint("tcp/127.0.0.1:7447")
    assert is_loopback_endpoint("tcp/[::1]:7447")
    assert not is_loopback_endpoint("tcp/127.example.com:7447")
    assert not is_loopback_endpoint("tcp/0.0.0.0:7447")
