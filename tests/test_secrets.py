"""Secrets stay secret (issue 27, item 8): a secret parameter or token is never shown (the
launch log, --print, the logs, error messages), the launch folder is private, each secret
reaches only the component that uses it, and --print writes nothing.

The end-to-end tests run the real plem-launch with an AI server API key (a parameter), the
bridge's and the AI server's tokens (the environment), and a user component whose
``password`` parameter is secret by its name alone and which prints it."""

import contextlib
import hashlib
import json
import os
import secrets as random_secrets
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from conftest import (Collector, Launch, clean_env, component_node, free_port, node_pids,
                      robot_name, user_component, wait_for)
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus

#: One value per secret, random per run (a value that is in no file of the checkout).
KEYS = {name: f"{name}-{random_secrets.token_hex(12)}"
        for name in ("api_key", "password", "bridge_token", "readonly_token", "ai_env")}
SECRET_ENV = {"PLEM_BRIDGE_TOKEN": KEYS["bridge_token"],
              "PLEM_BRIDGE_READONLY_TOKEN": KEYS["readonly_token"],
              "PLEM_AI_API_KEY": KEYS["ai_env"]}
#: Which component may hold which environment variable.
OWNER = {"PLEM_BRIDGE_TOKEN": "bridge", "PLEM_BRIDGE_READONLY_TOKEN": "bridge",
         "PLEM_AI_API_KEY": "ai_server"}

VAULT_NODE = component_node("vault", ready='''
import hashlib
password = str(ctx.params.get("password"))
print("vault password " + password, flush=True)
print("vault password sha " + hashlib.sha256(password.encode()).hexdigest(), flush=True)
seen = sorted(k for k in os.environ if k in ("PLEM_BRIDGE_TOKEN", "PLEM_AI_API_KEY",
                                             "PLEM_BRIDGE_READONLY_TOKEN"))
print("vault sees secrets [" + ",".join(seen) + "]", flush=True)
''')

VAULT_LAUNCH = f'''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry


def generate_bringup():
    vault = Component("vault", node="my_vault", summary="a user component with a password",
                      after=("rt_driver",))
    return Bringup(description_package="wim_description", planner=False,
                   components=(*registry(), vault),
                   parameters={{"ai_server": {{"api_key": {KEYS["api_key"]!r}}},
                               "vault": {{"password": {KEYS["password"]!r}, "greeting": "hi"}}}})
'''


def _no_secret_in(text: str, where: str) -> None:
    for name, value in KEYS.items():
        assert value not in text, f"the {name} is in {where}"


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes()
    return dict(item.decode(errors="replace").partition("=")[::2]
                for item in raw.split(b"\0") if item)


def _plan_of(pid: int) -> Path:
    # a forked component's command line is one string (setproctitle), a fresh one's is not
    argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().replace("\0", " ").split()
    return Path(argv[argv.index("--plan") + 1])


def _fork_servers(parent: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (entry / "cmdline").read_bytes().decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and "plem_runtime.launch.fork_server" in cmd:
            out.append(int(entry.name))
    return out


def _status(launch: Launch, robot: str) -> tuple[m.SupervisorStatus, bytes]:
    key = keys.key(keys.SUPERVISOR_STATUS, robot)
    with Bus.open(robot, connect=[launch.endpoint]) as bus:
        col = Collector(bus.session, key)
        wait_for(lambda: col.of(key), timeout=10, what="the supervisor's status")
        raw = col.of(key)[-1][2]
        col.close()
    return m.decode(raw, m.SupervisorStatus), raw


def _pids(status: m.SupervisorStatus) -> dict[str, int]:
    return {c.name: c.pid for c in status.components if c.pid is not None}


@contextlib.contextmanager
def _shared_root():
    """A launch root as /tmp is (world-writable, sticky, where every user can reach it), in
    the system's temporary folder; removed afterwards."""
    root = Path(tempfile.mkdtemp(prefix="plem-secrets-"))
    try:
        root.chmod(0o1777)
        yield root
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _launch(tmp_path: Path, root: Path, robot: str, *args: str) -> Launch:
    """The vault launch, on ``root``."""
    launch_file, env = user_component(tmp_path, "my_vault", VAULT_NODE, VAULT_LAUNCH)
    launch = Launch(tmp_path, str(launch_file), f"robot_name:={robot}",
                    f"bridge_port:={free_port()}", *args,
                    env={**env, **SECRET_ENV}, root=root)
    launch.robot = robot
    return launch


@pytest.fixture(scope="module")
def vault(request, tmp_path_factory):
    """One launch for the tests that only look at it."""
    with _shared_root() as root:
        launch = _launch(tmp_path_factory.mktemp("vault"), root, robot_name(request))
        try:
            launch.ready(90)
            launch.wait_line("vault sees secrets")
            yield launch
        finally:
            launch.stop()


# what is shown -----------------------------------------------------------------------------
def test_no_secret_in_the_launch_output_the_logs_or_the_status(vault):
    _no_secret_in(vault.text, "plem-launch's output")
    assert "'api_key': '***'" in vault.text  # the plan as the log shows it
    assert "vault password ***" in vault.text  # what a component printed, masked
    for log in (vault.launch_dir() / "logs").iterdir():
        _no_secret_in(log.read_text(errors="replace"), str(log.name))
    _, raw = _status(vault, vault.robot)
    _no_secret_in(raw.decode(), "the supervisor's status")


def test_print_writes_nothing_and_shows_no_secret(tmp_path):
    launch_file, env = user_component(tmp_path, "my_vault", VAULT_NODE, VAULT_LAUNCH)
    root = tmp_path / "root"
    proc = subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", "--print",
                           str(launch_file)], capture_output=True, text=True, timeout=120,
                          env=clean_env(PLEM_LAUNCH_ROOT=str(root), **env, **SECRET_ENV))
    assert proc.returncode == 0, proc.stderr
    _no_secret_in(proc.stdout + proc.stderr, "--print")
    assert "'api_key': '***'" in proc.stdout and "'password': '***'" in proc.stdout
    assert "'greeting': 'hi'" in proc.stdout  # what is not secret is shown as it is
    assert "launch dir:   (none: --print writes nothing)" in proc.stdout
    assert not root.exists(), list(root.rglob("*"))


# the launch folder ---------------------------------------------------------------------------
def test_the_launch_folder_and_everything_in_it_are_private(vault):
    folder = vault.launch_dir()
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert stat.S_IMODE((folder / "logs").stat().st_mode) == 0o700
    assert stat.S_IMODE((folder / "plan.json").stat().st_mode) == 0o600
    # all but what components write themselves, which holds no secret (a simulated arm's
    # pose, collision capsules): the folder keeps those private
    files = [p for p in folder.rglob("*") if p.is_file() and p.name != "sim_state.json"
             and not p.name.startswith("collision_")]
    assert {"vault.log", "plan.ai_server.json", "supervisor.pid", "robot.urdf"} <= \
        {p.name for p in files}
    for path in files:
        assert stat.S_IMODE(path.stat().st_mode) & 0o077 == 0, \
            f"{path.relative_to(folder)} is {oct(path.stat().st_mode)}"


def _as_nobody(*acts) -> list[str]:
    """Run each ``act`` in a forked child that became the user nobody: 'allowed' or
    'refused' (PermissionError) for each."""
    import pwd

    nobody = pwd.getpwnam("nobody")
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # no exec: the checkout's interpreter may be out of nobody's reach
        try:
            os.close(r)
            os.setgroups([])
            os.setgid(nobody.pw_gid)
            os.setuid(nobody.pw_uid)
            results = []
            for act in acts:
                try:
                    act()
                    results.append("allowed")
                except PermissionError:
                    results.append("refused")
            os.write(w, " ".join(results).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        out = f.read().decode()
    os.waitpid(pid, 0)
    return out.split()


@pytest.mark.skipif(os.geteuid() != 0, reason="acting as another local user needs root")
def test_another_local_user_can_neither_read_nor_plant_files(vault):
    folder = vault.launch_dir()
    assert _as_nobody(lambda: os.listdir(folder.parent),  # the root is theirs to use, as /tmp
                      lambda: os.listdir(folder),
                      lambda: (folder / "plan.json").read_text(),
                      lambda: (folder / "logs" / "vault.log").read_text(),
                      lambda: (folder / "planted").write_text("x")) == \
        ["allowed", "refused", "refused", "refused", "refused"]


def _refused(tmp_path: Path, root: Path) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command",
                        f"zenoh_listen:=tcp/127.0.0.1:{free_port()}", "bridge:=false",
                        "ai_server:=false", "planner:=false"],
                       capture_output=True, text=True, timeout=120,
                       env=clean_env(PLEM_LAUNCH_ROOT=str(root)))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "ERROR:" in r.stderr and "WHAT:" in r.stderr and "HOW:" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert not list(root.glob("wim_launch_*")), "a launch folder was made in an unsafe root"
    assert not node_pids(str(root))
    return r


def test_a_launch_root_others_may_write_without_the_sticky_bit_is_refused(tmp_path):
    root = tmp_path / "open"
    root.mkdir()
    root.chmod(0o777)
    r = _refused(tmp_path, root)
    assert "writable by others" in r.stderr and str(root) in r.stderr, r.stderr


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a folder to another user needs root")
def test_a_launch_root_owned_by_another_user_is_refused(tmp_path):
    import pwd

    root = tmp_path / "theirs"
    root.mkdir()
    os.chown(root, pwd.getpwnam("nobody").pw_uid, -1)
    r = _refused(tmp_path, root)
    assert "owned by" in r.stderr and "nobody" in r.stderr, r.stderr


# who gets what ---------------------------------------------------------------------------------
def _check_each_secret_reaches_only_its_component(launch: Launch, forked: bool) -> None:
    status, _ = _status(launch, launch.robot)
    pids = _pids(status)
    assert {"rt_driver", "controller_manager", "bridge", "ai_server", "vault"} <= set(pids)
    # the environment: /proc/<pid>/environ, the fork servers' (a forked component's
    # /proc/environ is its server's), and what a component's os.environ holds
    for name, pid in pids.items():
        env = _environ(pid)
        for var, value in SECRET_ENV.items():
            if OWNER[var] != name:
                assert var not in env and value not in "\0".join(env.values()), \
                    f"{name}'s /proc/{pid}/environ holds {var}"
    servers = _fork_servers(launch.proc.pid)
    assert bool(servers) == forked, servers
    for pid in servers:
        assert not set(SECRET_ENV) & set(_environ(pid)), f"fork server {pid} holds a token"
    assert "vault sees secrets []" in launch.text
    # the plans: the shared one has no secret, each component's has only its own
    public_text = (launch.launch_dir() / "plan.json").read_text()
    _no_secret_in(public_text, "plan.json")
    assert '"greeting": "hi"' in public_text  # the rest of the parameters stay
    for name, pid in pids.items():
        plan = _plan_of(pid).read_text()
        mine = {"ai_server": "api_key", "vault": "password"}.get(name)
        for key, value in KEYS.items():
            if key in ("api_key", "password") and key != mine:
                assert value not in plan, f"{name}'s plan {_plan_of(pid).name} holds the {key}"
    sha = hashlib.sha256(KEYS["password"].encode()).hexdigest()
    assert f"vault password sha {sha}" in launch.text  # the vault got its own password


def _check_the_owners_use_their_secrets(launch: Launch) -> None:
    import websockets.exceptions
    import websockets.sync.client as wsc

    ai = f"ws://127.0.0.1:{launch.ai_port}"
    with pytest.raises(websockets.exceptions.InvalidStatus):
        wsc.connect(ai, open_timeout=10).close()
    with wsc.connect(ai, open_timeout=10,
                     additional_headers={"Authorization": f"Api-Key {KEYS['api_key']}"}) as ws:
        assert ws.recv(10)  # the server's metadata: the key was accepted
    bridge_port = int(next(a for a in launch.proc.args if a.startswith("bridge_port:="))[13:])
    with wsc.connect(f"ws://127.0.0.1:{bridge_port}/", open_timeout=10,
                     additional_headers={"Authorization":
                                         f"Bearer {KEYS['bridge_token']}"}) as ws:
        ws.send(json.dumps({"op": "call_service", "service": "/rosapi/get_time", "id": "t"}))
        reply = json.loads(ws.recv(10))
        assert reply["op"] == "service_response" and reply["result"], reply


def test_each_secret_reaches_only_its_component(vault):
    _check_each_secret_reaches_only_its_component(vault, forked=True)
    _check_the_owners_use_their_secrets(vault)


def test_each_secret_reaches_only_its_component_without_the_fork_server(request, tmp_path):
    """Fresh processes (fork_server:=false, or a restart once a server is gone) get their
    environment from the supervisor directly. The component's own secret plan is removed
    when the launch ends."""
    with _shared_root() as root, _launch(tmp_path, root, robot_name(request),
                                         "fork_server:=false",
                                         "robot_state_publisher:=false") as launch:
        launch.ready(90)
        launch.wait_line("vault sees secrets")
        _check_each_secret_reaches_only_its_component(launch, forked=False)
        _check_the_owners_use_their_secrets(launch)
        folder = launch.launch_dir()
        assert {p.name for p in folder.glob("plan*.json")} == {
            "plan.json", "plan.ai_server.json", "plan.vault.json"}
        assert launch.stop() == 0
        assert [p.name for p in folder.glob("plan*.json")] == ["plan.json"]
    _no_secret_in(launch.text, "plem-launch's output")


# the rules, without processes -------------------------------------------------------------------
def test_what_counts_as_a_secret():
    from plem_runtime.secrets import is_secret, looks_secret

    for name in ("api_key", "token", "PLEM_BRIDGE_TOKEN", "password", "db_passwd",
                 "client_secret", "private-key", "key", "keys", "apiKey", "credentials"):
        assert looks_secret(name), name
    for name in ("host", "port", "keyframes", "monkey", "token_file", "key_path", "secret_dir",
                 "max_message_bytes", "origins"):
        assert not looks_secret(name), name
    assert is_secret("backend_params", declared=("backend_params",))


def test_secret_parameters_are_redacted_stripped_and_found_at_any_depth():
    from plem_runtime.secrets import REDACTED, redact, strip, values

    params = {"host": "0.0.0.0", "api_key": "k1-value", "login": "me", "empty_token": "",
              "policies": {"pi": {"type": "remote_openpi",
                                  "params": {"uri": "ws://gpu:8000", "api_key": "k2-value"}}},
              "peers": [{"name": "a", "password": "k3-value"}]}
    shown = redact(params, declared=("login",))
    assert shown["api_key"] == shown["login"] == REDACTED and shown["host"] == "0.0.0.0"
    assert shown["policies"]["pi"]["params"] == {"uri": "ws://gpu:8000", "api_key": REDACTED}
    assert shown["peers"] == [{"name": "a", "password": REDACTED}]
    assert shown["empty_token"] == ""  # nothing to hide: shown as it is
    kept = strip(params, declared=("login",))
    assert "api_key" not in kept and "login" not in kept and kept["host"] == "0.0.0.0"
    assert kept["policies"]["pi"]["params"] == {"uri": "ws://gpu:8000"}
    assert sorted(values(params, declared=("login",))) == ["k1-value", "k2-value", "k3-value",
                                                           "me"]
    assert params["api_key"] == "k1-value"  # copies: the plan itself is left as it is


def test_a_secret_variable_reaches_only_the_components_that_declare_it():
    from plem_runtime.secrets import component_env

    environ = {"PATH": "/bin", "HF_TOKEN": "user's", "PLEM_BRIDGE_TOKEN": "b",
               "PLEM_AI_API_KEY": "a", "PLEM_UNDECLARED_SECRET": "u", "PLEM_LAUNCH_ROOT": "/r"}
    declared = {"bridge": ["PLEM_BRIDGE_TOKEN"], "ai_server": ["PLEM_AI_API_KEY"],
                "rt_driver": []}
    shared, own = component_env(environ, declared, "bridge")
    assert own == {"PLEM_BRIDGE_TOKEN": "b"}
    assert shared == {"PATH": "/bin", "HF_TOKEN": "user's", "PLEM_LAUNCH_ROOT": "/r"}
    assert component_env(environ, declared, "rt_driver") == (shared, {})


def test_the_mask_hides_every_secret_value_in_a_line():
    from plem_runtime.secrets import Masker

    mask = Masker(["abcdef", "abcdefgh", "xy"])
    assert mask("key abcdefgh and abcdef, xy") == "key *** and ***, xy"  # xy: too short


def test_an_invalid_secret_parameter_is_not_echoed_in_the_error():
    import msgspec

    from plem_runtime.errors import ConfigError
    from plem_runtime.plan import load_config

    class Login(msgspec.Struct):
        password: int = 0

    with pytest.raises(ConfigError) as err:
        load_config(Login, {"password": "hunter2-is-secret"}, where="vault")
    assert "hunter2-is-secret" not in err.value.render()
    assert "password" in err.value.render()


def test_a_bad_line_of_the_bridge_token_file_is_not_echoed(tmp_path):
    from nodes.bridge import BridgeParams, load_tokens
    from plem_runtime.errors import ConfigError

    tokens = tmp_path / "tokens"
    tokens.write_text("# role after the token\noperator s3cret-token-value\n")  # swapped
    with pytest.raises(ConfigError) as err:
        load_tokens(BridgeParams(token_file=str(tokens)))
    text = err.value.render()
    assert "s3cret-token-value" not in text and "line 2" in text, text


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a folder to another user needs root")
def test_old_launch_folders_are_pruned_but_never_another_users_or_a_link(tmp_path,
                                                                         monkeypatch):
    import pwd

    from plem_runtime.launch import launch_folder

    root = tmp_path / "root"
    root.mkdir()
    monkeypatch.setenv("PLEM_LAUNCH_ROOT", str(root))
    theirs = root / "wim_launch_00000000_000000"  # the oldest of all
    theirs.mkdir()
    os.chown(theirs, pwd.getpwnam("nobody").pw_uid, -1)
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "keep").write_text("x")
    (root / "wim_launch_00000000_000001").symlink_to(target)
    mine = []
    for n in range(4):
        mine.append(root / f"wim_launch_20000101_00000{n}")
        mine[-1].mkdir()
        os.utime(mine[-1], (1e9 + n, 1e9 + n))
    os.utime(theirs, (1, 1))
    removed = launch_folder.prune(keep=2)
    assert sorted(removed) == [root.resolve() / p.name for p in mine[:2]]
    assert theirs.is_dir() and (target / "keep").is_file()
