"""`plem systemd`: units for each layout verify clean with systemd-analyze; their ExecStart
really brings the robot up and speaks sd_notify to a fake NOTIFY_SOCKET; installs are all or
nothing."""

import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from conftest import clean_env, free_port, run_plem, wait_for

needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze is not installed (apt install "
                                          "systemd)")


def generate(out: Path, *args: str, **kw):
    return run_plem("systemd", "generate", "--output", str(out), *args, **kw)


def unit(path: Path) -> dict[str, list[str]]:
    """key -> values of a unit file (comments dropped)."""
    out: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            k, _, v = line.partition("=")
            out.setdefault(k, []).append(v)
    return out


LAYOUTS = {
    "default": [],
    "per-component": ["--per-component"],
    "user": ["--user"],
    "user-per-component": ["--user", "--per-component"],
    "options": ["--user-name", "root", "--group", "root", "--cpu-affinity", "0",
                "--working-directory", "/", "--watchdog-sec", "10", "robot_name:=opt"],
    "some-components": ["bridge:=false", "ai_server:=false", "planner:=false",
                        "--per-component"],
}


@needs_analyze
@pytest.mark.parametrize("layout", LAYOUTS)
def test_units_verify_clean(tmp_path, layout):
    r = generate(tmp_path / "u", *LAYOUTS[layout])
    assert r.returncode == 0, r.stderr
    assert "verified: systemd-analyze verify reports nothing" in r.stdout
    files = sorted((tmp_path / "u").iterdir())
    r = run_plem("systemd", "verify", *map(str, files),
                 *(["--user"] if "--user" in LAYOUTS[layout] else []))
    assert r.returncode == 0 and "verify clean" in r.stdout, r.stdout + r.stderr
    assert not [f for f in files if ".plem-" in f.name]  # no temporaries left


@needs_analyze
def test_a_launch_file_and_path_arguments(tmp_path, make_pkg):
    pkg = make_pkg("sysbot")
    r = run_plem("create-description", "--name", "lf", "--dof", "6", "--output",
                 str(tmp_path))
    assert r.returncode == 0, r.stderr
    launch_file = tmp_path / "lf_description" / "launch" / "bringup.launch.py"
    r = generate(tmp_path / "u", str(tmp_path / "lf_description"), str(launch_file),
                 cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    service = unit(tmp_path / "u" / "plem-lf.service")
    assert str(launch_file) in service["ExecStart"][0]
    r = generate(tmp_path / "v", f"description_package:={pkg}")
    assert r.returncode == 0, r.stderr
    service = unit(tmp_path / "v" / "plem-sysbot.service")
    assert f"description_package:={pkg}" in service["ExecStart"][0]
    env = dict(e.split("=", 1) for e in service["Environment"])
    assert str(pkg.parent) in env["PLEM_PACKAGE_PATH"].split(":")
    # a relative path argument becomes absolute: the unit has its own working directory
    assert run_plem("security", "init", "--out", str(tmp_path / "prof")).returncode == 0
    r = generate(tmp_path / "w", "zenoh_security:=prof", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    service = unit(tmp_path / "w" / "plem-wim.service")
    assert f"zenoh_security:={tmp_path / 'prof'}" in service["ExecStart"][0]


def test_a_broken_unit_fails_verify(tmp_path):
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    assert generate(tmp_path / "u").returncode == 0
    path = tmp_path / "u" / "plem-wim.service"
    path.write_text(path.read_text().replace("RestartSec=2", "RestartSec=soon")
                    .replace("[Install]", "[Install]\nWantedBye=multi-user.target"))
    r = run_plem("systemd", "verify", str(path))
    assert r.returncode == 1 and "FAILED: 2 warning(s)" in r.stdout, r.stdout


def test_the_single_unit_has_what_production_needs(tmp_path):
    r = generate(tmp_path / "u", "--cpu-affinity", "1", "--user-name", "root")
    assert r.returncode == 0, r.stderr
    s = unit(tmp_path / "u" / "plem-wim.service")
    for key, value in (("Type", "notify"), ("NotifyAccess", "main"), ("Restart", "on-failure"),
                       ("KillMode", "mixed"), ("LimitMEMLOCK", "infinity"),
                       ("LimitRTPRIO", "80"), ("CPUAffinity", "1"), ("User", "root"),
                       ("NoNewPrivileges", "yes"), ("ProtectSystem", "full"),
                       ("SyslogIdentifier", "plem-wim"), ("RestartPreventExitStatus", "78")):
        assert s[key] == [value], key
    for key in ("WatchdogSec", "RestartSec", "StartLimitIntervalSec", "StartLimitBurst",
                "TimeoutStopSec"):
        assert int(s[key][0]) > 0, key
    # the components stop at once: the longest SIGINT-then-SIGTERM escalation, and the RT
    # driver's covers its category-1 stop
    assert int(s["TimeoutStopSec"][0]) >= 2 * 5
    exe = shlex.split(s["ExecStart"][0])[0]
    assert os.path.isabs(exe) and exe.endswith("plem-launch") and os.access(exe, os.X_OK)
    text = (tmp_path / "u" / "plem-wim.service").read_text()
    for left_out in ("PrivateDevices=", "RestrictRealtime=", "PrivateTmp="):
        assert re.search(rf"^#\s+{left_out}", text, re.M), left_out  # explained, not set


def test_per_component_ordering(tmp_path):
    r = generate(tmp_path / "u", "--per-component", "robot_name:=pc")
    assert r.returncode == 0, r.stderr
    u = tmp_path / "u"
    target = unit(u / "plem-pc.target")
    assert "plem-pc-router.service" in target["Wants"][0]
    cm = unit(u / "plem-pc-controller_manager.service")
    assert cm["Requires"] == ["plem-pc-router.service"]
    # started with the RT driver, but not After= it: systemd stops in the reverse order of
    # After=, and the driver's category-1 stop must not wait for the others' stops
    assert cm["After"][-1] == "plem-pc-router.service"
    assert "plem-pc-rt_driver.service" in cm["Wants"][-1]
    assert cm["PartOf"] == ["plem-pc.target"]
    planner = unit(u / "plem-pc-planner.service")
    assert planner["After"][-1] == "plem-pc-router.service"
    assert {"plem-pc-rt_driver.service", "plem-pc-controller_manager.service"} <= \
        set(planner["Wants"][-1].split())
    assert "--only=planner" in planner["ExecStart"][0]
    assert "--only=router" in unit(u / "plem-pc-router.service")["ExecStart"][0]
    rt = unit(u / "plem-pc-rt_driver.service")
    assert "LimitRTPRIO" in rt and rt["LimitMEMLOCK"] == ["infinity"]
    # the controller manager's loop asks for SCHED_FIFO too, but locks no memory
    assert "LimitRTPRIO" in cm and "LimitMEMLOCK" not in cm
    assert "LimitRTPRIO" not in planner
    # a configuration error (exit 78) ends a unit for good: restarting cannot fix it
    for name in ("router", "rt_driver", "controller_manager", "planner"):
        assert unit(u / f"plem-pc-{name}.service")["RestartPreventExitStatus"] == ["78"], name


def test_bad_arguments_write_nothing(tmp_path):
    r = generate(tmp_path / "u", "description_package:=no_such_description")
    assert r.returncode != 0 and "Traceback" not in r.stderr and "HOW:" in r.stderr
    r = generate(tmp_path / "u", "no_such_arg:=1")
    assert r.returncode != 0 and "no_such_arg" in r.stderr
    assert not (tmp_path / "u").exists()


# --- the units run ---------------------------------------------------------------------
class NotifySocket:
    """A fake systemd: receives sd_notify datagrams in a thread, stamped on arrival."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while self.running:
            try:
                self.messages.append((time.monotonic(), self.sock.recv(4096).decode()))
            except socket.timeout:
                pass

    def pings(self) -> list[float]:
        return [t for t, msg in list(self.messages) if msg == "WATCHDOG=1"]

    def has(self, fragment: str) -> bool:
        return any(fragment in msg for _, msg in list(self.messages))

    def close(self) -> None:
        self.running = False
        self.thread.join(2)
        self.sock.close()


class Service:
    """Runs a unit's ExecStart with its Environment=, as systemd would (plus the fake
    NOTIFY_SOCKET, WATCHDOG_USEC and journald's JOURNAL_STREAM)."""

    def __init__(self, path: Path, tmp: Path, watchdog_usec: int = 1_000_000) -> None:
        u = unit(path)
        self.notify = NotifySocket(tmp / f"{path.stem}.notify")
        env = clean_env(PLEM_LAUNCH_ROOT=str(tmp / "launch"), NOTIFY_SOCKET=str(self.notify.path),
                        WATCHDOG_USEC=str(watchdog_usec), JOURNAL_STREAM="8:1234",
                        INVOCATION_ID="0123456789abcdef")
        for e in u.get("Environment", []):
            k, _, v = e.strip('"').partition("=")
            env[k] = v
        self.lines: list[tuple[float, str]] = []
        self.proc = subprocess.Popen(shlex.split(u["ExecStart"][0]), env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def line(self, fragment: str, timeout: float = 30.0) -> float:
        """When a line holding ``fragment`` arrived."""
        return wait_for(lambda: next((t for t, ln in list(self.lines) if fragment in ln), None),
                        timeout, what=f"{fragment!r} in:\n" + "\n".join(
                            ln for _, ln in self.lines))

    @property
    def text(self) -> str:
        return "\n".join(ln for _, ln in self.lines)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(60)
        finally:
            self.notify.close()


def _ports() -> list[str]:
    return [f"zenoh_listen:=tcp/127.0.0.1:{free_port()}", f"ai_port:={free_port()}",
            f"bridge_port:={free_port()}"]


def _pings_while_hung(svc: "Service", component: str) -> tuple[list[float], float]:
    """SIGSTOP the component's process; (the watchdog pings between the supervisor noticing
    and the component running again, when it ran again)."""
    pid = int(re.findall(rf"{component}: started, pid (\d+)", svc.text)[-1])
    since = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    hung = wait_for(lambda: next((t for t, ln in list(svc.lines) if t > since and
                                  f"{component}: running -> " in ln), None), timeout=30,
                    what=f"{component} seen hung")
    back = wait_for(lambda: next((t for t, ln in list(svc.lines) if t > hung and
                                  f"{component}: starting -> running" in ln), None),
                    timeout=30, what=f"{component} back")
    # the window is several ping intervals long, so pinging through it could not hide;
    # the line saying it runs again reaches us through a pipe, the ping as a datagram, so
    # the first ping once healthy can come a few tens of ms before the line
    assert back - hung > 0.45, (hung, back)
    return [t for t in svc.notify.pings() if hung + 0.05 < t < back - 0.2], back


def test_the_single_unit_runs_notifies_and_its_watchdog_follows_health(tmp_path):
    r = generate(tmp_path / "u", "robot_name:=sdbot", *_ports())
    assert r.returncode == 0, r.stderr
    svc = Service(tmp_path / "u" / "plem-sdbot.service", tmp_path, watchdog_usec=400_000)
    try:
        wait_for(lambda: svc.notify.has("READY=1"), timeout=60, what="READY=1")
        wait_for(lambda: len(svc.notify.pings()) >= 7, timeout=20, what="watchdog pings")
        pings = svc.notify.pings()
        # every half WATCHDOG_USEC: the mean gap as a ratio of that, over six gaps (one
        # late wake-up of a busy machine moves it little; pinging at the watchdog's own
        # interval, or at every loop step, would not pass)
        mean = (pings[6] - pings[0]) / 6
        assert 0.6 < mean / 0.2 < 1.5, [b - a for a, b in zip(pings, pings[1:])]
        # journald: no colours, syslog priorities, the component as a prefix
        assert "\x1b[" not in svc.text
        assert any(ln.startswith("<6>[rt_driver] INFO:") for _, ln in svc.lines)
        # (the planner's start-up warning about tcp, a frame with no collision geometry,
        # is gone: as in MoveIt, such a link is not warned about) every level maps
        levels = [(ln.split("] ", 1)[1].split(":", 1)[0], ln[:3]) for _, ln in svc.lines
                  if re.match(r"<\d>\[\w+\] [A-Z]+:", ln)]
        assert levels and all({"INFO": "<6>", "WARNING": "<4>", "ERROR": "<3>"}.get(lv, p) == p
                              for lv, p in levels), levels
        # a hung optional component (the planner): restarted, and the pings go on (a slow
        # one outlasting WatchdogSec had systemd restart the RT driver too)
        during, _ = _pings_while_hung(svc, "planner")
        assert during
        # a hung core component (the controller manager): no ping until it runs again
        during, back = _pings_while_hung(svc, "controller_manager")
        assert not during, during
        wait_for(lambda: any(t > back for t in svc.notify.pings()), timeout=5,
                 what="pings again once healthy")
    finally:
        code = svc.stop()
    assert code == 0, svc.text
    assert svc.notify.has("STOPPING=1")


def test_per_component_units_run_and_a_failed_component_ends_its_unit(tmp_path):
    r = generate(tmp_path / "u", "--per-component", "robot_name:=pcbot", "planner:=false",
                 "bridge:=false", "ai_server:=false", *_ports())
    assert r.returncode == 0, r.stderr
    u = tmp_path / "u"
    services = []
    try:
        for part in ("router", "rt_driver", "controller_manager"):  # systemd's After= order
            svc = Service(u / f"plem-pcbot-{part}.service", tmp_path)
            services.append(svc)
            wait_for(lambda: svc.notify.has("READY=1"), timeout=60, what=f"{part} READY=1")
        cm = services[2]
        # (the line is printed before READY=1 is sent, but read by another thread)
        wait_for(lambda: "controller_manager running for robot 'pcbot'" in cm.text,
                 timeout=10, what=lambda: f"the ready line in:\n{cm.text}")
        # the controller manager crashes: its unit ends non-zero, for systemd to restart it
        pid = int(re.search(r"controller_manager: started, pid (\d+)", cm.text).group(1))
        os.kill(pid, signal.SIGKILL)
        assert cm.proc.wait(30) != 0
        assert services[1].proc.poll() is None  # the driver's unit lives on
    finally:
        for svc in reversed(services):
            svc.stop()
    assert services[0].proc.returncode == 0 and services[1].proc.returncode == 0


# --- install ---------------------------------------------------------------------------
def test_install_into_a_root(tmp_path):
    root = tmp_path / "root"
    r = run_plem("systemd", "install", "--root", str(root), "robot_name:=inst")
    assert r.returncode == 0, r.stderr
    installed = root / "etc" / "systemd" / "system" / "plem-inst.service"
    assert installed.is_file() and "systemctl enable --now plem-inst.service" in r.stdout
    r = run_plem("systemd", "install", "--root", str(root), "--per-component",
                 "robot_name:=inst")
    assert r.returncode == 0, r.stderr
    assert (root / "etc" / "systemd" / "system" / "plem-inst.target").is_file()
    home = tmp_path / "home"
    r = run_plem("systemd", "install", "--user", "--root", str(root), "robot_name:=inst",
                 env=clean_env(HOME=str(home)))
    assert r.returncode == 0, r.stderr
    assert list(root.rglob(".config/systemd/user/plem-inst.service"))
    # asked to enable where systemd does not run (this machine): nothing is written
    r = run_plem("systemd", "install", "--enable", "robot_name:=other")
    if not Path("/run/systemd/system").is_dir():
        assert r.returncode != 0 and "systemd is not running" in r.stderr
        assert not Path("/etc/systemd/system/plem-other.service").exists()


def test_install_is_all_or_nothing(tmp_path, monkeypatch):
    from plem_runtime.launch import systemd_units as systemd
    from plem_runtime.errors import PlemError

    folder = tmp_path / "units"
    folder.mkdir()
    (folder / "b.service").write_text("old b\n")
    calls = {"n": 0}
    real = os.replace

    def failing(src, dst):
        calls["n"] += 1
        if calls["n"] == 4:  # a in, b's old aside, b in, then c fails
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", failing)  # atomicio.write_all's renames
    with pytest.raises(PlemError) as err:
        systemd.write_all({"a.service": "new a\n", "b.service": "new b\n",
                           "c.service": "new c\n"}, folder)
    assert "nothing was changed" in str(err.value)
    assert sorted(p.name for p in folder.iterdir()) == ["b.service"]
    assert (folder / "b.service").read_text() == "old b\n"


def test_a_slow_arms_stop_is_never_cut_short(tmp_path, make_pkg):
    """stop_time_bound() existed, but the supervisor's stop_timeout (5 s) and the units'
    TimeoutStopSec ignored it: an arm that needs 21 s to brake from full speed would be
    SIGTERMed (then SIGKILLed, which skips the brakes) mid-stop."""
    import re as re_

    from plem_runtime.launch.restart_policy import plan_policy
    from plem_runtime.launch.standalone import plan_for
    from plem_runtime.rt.safety import stop_time_bound

    pkg = make_pkg("slowbot")
    limits = pkg / "config" / "joint_limits.yaml"
    text = re_.sub(r"max_acceleration: [0-9.]+", "max_acceleration: 0.2", limits.read_text())
    limits.write_text(re_.sub(r"max_jerk: [0-9.]+", "max_jerk: 1.0", text))
    plan = plan_for(str(pkg), robot_name="slowbot", connect=None, component="rt_driver",
                    params={})
    bound = stop_time_bound(plan.joints)
    assert bound > 20
    assert plan_policy(plan, "rt_driver").stop_timeout >= bound
    for layout, name in (([], "plem-slowbot.service"),
                         (["--per-component"], "plem-slowbot-rt_driver.service")):
        out = tmp_path / f"u{len(layout)}"
        r = generate(out, f"description_package:={pkg}", *layout)
        assert r.returncode == 0, r.stderr
        # SIGINT, stop_timeout (covering the stop), SIGTERM, stop_timeout again
        assert int(unit(out / name)["TimeoutStopSec"][0]) >= 2 * bound, layout
