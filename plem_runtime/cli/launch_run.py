"""The body of ``plem-launch`` (see plem_runtime.cli.launch_command, which starts the fork
server before it imports this module and all it needs)."""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

from plem_runtime import PROTOCOL_VERSION, __version__
from plem_runtime.launch import launch_folder, sd_notify
from plem_runtime.bus.addresses import is_loopback_endpoint
from plem_runtime.bus.session import Bus, open_session
from plem_runtime.cli.main import run_main
from plem_runtime.errors import ExitCode, UsageError
from plem_runtime.launch.bringups import integrated, profile, profiles, registry
from plem_runtime.launch.launch_file import load_launch_file
from plem_runtime.launch.arguments import arguments_help, from_bringup, parse
from plem_runtime.launch.node_runtime import install_stop_handlers
from plem_runtime.description.package_path import PackagePath
from plem_runtime.launch.resolve import describe, resolve, write_plan
from plem_runtime.launch.log_output import LogPump, Output
from plem_runtime.launch.supervisor import Supervisor
from plem_runtime.secrets import Masker

USAGE = """usage: plem-launch [--print] [--only=PART] [PROFILE | PACKAGE LAUNCH_FILE] [name:=value ...]

Bring a robot up from its description package: with no launch file, the integrated
launcher (bringup/plem_launch.py); PROFILE is one of bringup/profiles/ ({profiles}) or a
launch file's path. --only=router runs only this host's Zenoh router, --only=<component>
only that component (connecting to the router, and exiting when it fails so that systemd
restarts it): the per-component systemd layout. Arguments:
"""


def usage() -> str:
    return USAGE.format(profiles=", ".join(profiles())) + "\n".join(
        f"  {name + ':=':<22}{help}" for name, help in arguments_help(registry()).items())


def only_parts() -> tuple[str, ...]:
    return ("router", *(c.name for c in registry()))


def split_arguments(argv: list[str]):
    """A plem-launch command line as its --flags, name:=value arguments and positionals."""
    flags = [a for a in argv if a.startswith("--")]
    ros = [a for a in argv if ":=" in a and not a.startswith("--")]
    positional = [a for a in argv if a not in flags and a not in ros]
    for f in flags:
        if f.startswith("--only="):
            if f[7:] not in only_parts():
                raise UsageError(f"plem-launch: {f} names no part of the robot",
                                 what=f"--only= one of {', '.join(only_parts())}",
                                 why=f"Got '{f[7:]}'", how="For example --only=rt_driver")
            continue
        if f not in ("--print", "--help", "--version"):
            raise UsageError(f"plem-launch: unknown option {f}",
                             what="--print, --help, --version, --only=PART, or name:=value "
                                  "arguments",
                             why=f"'{f}' is not one of them",
                             how="Run `plem-launch --help`")
    if len(positional) > 2:
        raise UsageError(
            "plem-launch: too many positional arguments",
            what="plem-launch [<profile> | <package> <launch_file>] [name:=value ...]",
            why=f"Got {len(positional)} positional argument(s): {' '.join(positional)}",
            how="For example: plem-launch my_robot_description bringup.launch.py, or "
                "plem-launch description_package:=my_robot_description")
    return flags, ros, positional


def _only(plan, part: str):
    """The plan with only ``part`` enabled (the others run in their own units)."""
    import msgspec

    if part == "router" and not plan.zenoh.listen:
        raise UsageError("plem-launch: --only=router, but no router runs on this host",
                         what="zenoh_listen:= (this host's router endpoints)",
                         why="zenoh_connect:= alone joins another host's router",
                         how="Give zenoh_listen:=, or run the router unit on that host")
    comps = {}
    for name, c in plan.components.items():
        keep = name == part and c.enabled
        if name == part and not c.enabled:
            raise UsageError(f"plem-launch: --only={part}, but {part} is off",
                             what=f"{part} enabled in these arguments",
                             why=f"{c.reason}", how=f"Drop {part}:=false, or the unit")
        comps[name] = msgspec.structs.replace(
            c, enabled=keep, reason=c.reason if keep else "runs in its own unit")
    plan = msgspec.structs.replace(plan, components=comps)
    write_plan(plan)
    return plan


def _launch_file(package: str, name: str):
    pkg = PackagePath().resolve(package)
    path = Path(name)
    if not path.is_absolute():
        path = pkg.path / "launch" / name
    return load_launch_file(path)


def bringup_for(positional: list[str]):
    """The Bringup a command line names: none (the integrated launcher), a profile or a
    launch file's path, or a package and its launch file."""
    if not positional:
        return integrated()
    if len(positional) == 2:
        return _launch_file(*positional)
    name = positional[0]
    if name.endswith(".py") or "/" in name:
        return load_launch_file(Path(name).expanduser().resolve())
    return profile(name)


def main_inner(argv: list[str], forks=None) -> int:
    flags, ros, positional = split_arguments(argv)
    if "--help" in flags:
        print(usage())
        return int(ExitCode.OK)
    if "--version" in flags:
        print(f"plem-runtime {__version__} (Description Package Protocol {PROTOCOL_VERSION})")
        return int(ExitCode.OK)
    bringup = bringup_for(positional)
    args = parse(ros, from_bringup(bringup, registry()))
    out = Output()
    only = next((f[7:] for f in flags if f.startswith("--only=")), None)
    if forks is not None:
        if args.fork_server:
            forks.preload(args.components)
            for stream in forks.outputs:
                LogPump("fork_server", stream, out, None).start()
        else:
            forks.close(wait=0)
            forks = None
    return _launch(args, bringup, flags, only, out, forks)


def _phase(name: str) -> None:
    from plem_runtime.cli.launch_command import PHASES

    PHASES[name] = time.monotonic()


def _log_phases(out) -> None:
    """With PLEM_STARTUP_TIMES=1: plem-launch's own time before it spawns, by phase."""
    from plem_runtime.cli.launch_command import PHASES

    if os.environ.get("PLEM_STARTUP_TIMES") and "start" in PHASES:
        t0 = PHASES["start"]
        out("plem_launch", "INFO: startup: " + ", ".join(
            f"{name} +{(at - t0) * 1000:.0f} ms" for name, at in PHASES.items()
            if name != "start"))


def _launch(args, bringup, flags, only, out, forks) -> int:
    _phase("parsed")  # the imports, the bringup and its arguments
    res = resolve(args, create_folder="--print" not in flags)  # --print writes nothing
    _phase("resolved")
    enabled = [name for name, c in res.plan.components.items() if c.enabled]
    if only is not None:
        try:
            res.plan = _only(res.plan, only)
        except BaseException:  # nothing started in the folder: it does not stay, half-made
            launch_folder.discard(Path(res.plan.launch_dir) if res.plan.launch_dir else None)
            raise
    plan = res.plan
    out.mask = Masker(plan.secret_values(os.environ))
    for line in res.cache:
        out("plem_launch", line)
    for line in res.info:
        out("plem_launch", f"INFO: {line}")
    for line in res.simulated:
        out("plem_launch", f"WARNING: use_mock_hardware:=true: {line}: nothing drives the "
                           "real hardware")
    for warning in res.warnings:
        for line in warning.render().splitlines():
            out("plem_launch", line)
    router_here = bool(plan.zenoh.listen) and only in (None, "router")
    for ep in plan.zenoh.listen if not plan.zenoh.security else ():
        if not is_loopback_endpoint(ep):
            out("plem_launch", f"WARNING: the router listens on {ep}, beyond loopback, without "
                               "the security profile: anyone who reaches it can command the "
                               "robot (see plem security init, then zenoh_security:=DIR)")
    if "--print" in flags:
        print(describe(res, router_here))
        return int(ExitCode.OK)
    for line in describe(res, router_here).splitlines():
        out("plem_launch", f"INFO: {line}")
    try:
        return _supervise(plan, bringup, only, enabled, router_here, out, forks)
    finally:  # whatever ended the launch: the private plans' secrets are where the user keeps them
        launch_folder.remove_private_plans(plan)


def _supervise(plan, bringup, only, enabled, router_here, out, forks) -> int:
    stop = threading.Event()
    supervisors: list[Supervisor] = []  # the handler stops the arm first, once it runs
    install_stop_handlers(stop, first=lambda: supervisors and supervisors[0].stop_the_arm())
    if router_here:
        session = open_session("router", listen=plan.zenoh.listen, connect=plan.zenoh.remote,
                               user_config=plan.zenoh.user_config)
    else:
        session = open_session("client", connect=plan.zenoh.connect,
                               user_config=plan.zenoh.user_config)
    bus = Bus(session, plan.robot_name)
    _phase("router")
    _log_phases(out)
    hook = bringup.on_ready
    if only is not None and (not enabled or only != enabled[-1]):
        hook = None  # per-component units: the launch file's hook runs once, in the last

    def ready() -> None:
        what = "all components" if only is None else only
        out("plem_launch", f"INFO: {what} running for robot '{plan.robot_name}'")
        sd_notify.notify("READY=1", f"STATUS=robot {plan.robot_name}: {what} running")
        if hook is not None:
            threading.Thread(target=_run_hook, args=(hook, plan, out), daemon=True).start()

    # --only: systemd restarts this unit (Restart=on-failure): the supervisor does not retry
    restart_mode = "never" if only is not None and only != "router" else None
    supervisor = Supervisor(plan, launch_folder.plan_file(Path(plan.launch_dir)), bus=bus,
                            out=out, on_ready=ready, restart_mode=restart_mode,
                            publish_status=only is None, forks=forks)
    supervisor.stop_event = stop
    supervisors.append(supervisor)
    interval = sd_notify.watchdog_interval()
    last_ping = [0.0]

    def watchdog(healthy: bool) -> None:
        if interval is None or not healthy:
            return
        now = time.monotonic()
        if now - last_ping[0] >= interval:
            last_ping[0] = now
            sd_notify.notify("WATCHDOG=1")

    try:
        code = supervisor.run(watchdog=watchdog)
    finally:
        sd_notify.notify("STOPPING=1")
        bus.close()
    out("plem_launch", f"INFO: stopped (exit code {code}); logs in {plan.launch_dir}/logs")
    return code


def _run_hook(hook, plan, out) -> None:
    from plem_runtime.client import RobotClient

    try:
        # the components' own identity: under the security profile, the robot role's config
        with RobotClient(plan.robot_name, connect=plan.zenoh.connect,
                         config=plan.zenoh.client_config) as robot:
            hook(robot)
        out("plem_launch", "INFO: on_ready hook finished")
    except Exception as exc:  # a robot-specific hook failing must not take the robot down
        out("plem_launch", f"ERROR: the launch file's on_ready hook failed: "
                           f"{type(exc).__name__}: {exc}")


def main(argv: list[str], forks=None) -> int:
    return run_main(lambda a: main_inner(a, forks), argv)
