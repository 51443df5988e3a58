"""``plem systemd generate|verify|install``: run a robot under systemd.

    plem systemd generate [launch arguments | PACKAGE LAUNCH_FILE] [--output DIR] [--user]
                          [--per-component] [--user-name U] [--group G] [--cpu-affinity CPUS]
    plem systemd verify UNIT_OR_DIR ...
    plem systemd install [launch arguments ...] [--user] [--root DIR] [--enable] [--start]

The launch arguments are plem-launch's (``name:=value``); they are resolved and validated now,
so a unit never meets a bad package at boot. See :mod:`plem_runtime.launch.systemd_units` for the layouts.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from plem_runtime.launch import systemd_units as systemd
from plem_runtime.errors import ExitCode, PlemError, UsageError


def _unit_options(p) -> None:
    p.add_argument("--user", action="store_true",
                   help="a user unit (~/.config/systemd/user) instead of a system one")
    p.add_argument("--per-component", action="store_true",
                   help="one unit per component and one for the router, under "
                        "plem-<robot>.target (default: one unit for the robot)")
    p.add_argument("--user-name", metavar="USER", help="User= of the service (system units)")
    p.add_argument("--group", help="Group= of the service (system units)")
    p.add_argument("--working-directory", metavar="DIR", help="WorkingDirectory=")
    p.add_argument("--cpu-affinity", metavar="CPUS",
                   help="CPUAffinity= of the RT driver's unit, e.g. '2 3'")
    p.add_argument("--watchdog-sec", type=int, default=systemd.WATCHDOG_SEC,
                   help=f"WatchdogSec= (default {systemd.WATCHDOG_SEC}; 0: no watchdog)")


def add_parser(sub) -> None:
    p = sub.add_parser("systemd", help="generate, verify and install systemd units")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    g = actions.add_parser("generate", help="write the units for these launch arguments",
                           description="Write units that start what plem-launch would start "
                                       "with the same arguments.")
    g.add_argument("--output", default=".", metavar="DIR", help="where to write (default .)")
    _unit_options(g)
    g.set_defaults(run=run_generate, accepts_ros_args=True)
    v = actions.add_parser("verify", help="systemd-analyze verify; any warning fails")
    v.add_argument("paths", nargs="+", help="unit files or folders of them")
    v.add_argument("--user", action="store_true", help="user units")
    v.set_defaults(run=run_verify)
    i = actions.add_parser("install", help="write the units into systemd's folder")
    _unit_options(i)
    i.add_argument("--root", metavar="DIR",
                   help="install under this root instead of / (packaging, tests)")
    i.add_argument("--enable", action="store_true", help="also systemctl enable")
    i.add_argument("--start", action="store_true", help="also systemctl start")
    i.set_defaults(run=run_install, accepts_ros_args=True)


def _absolute(value: str) -> str:
    return str(Path(value).expanduser().resolve()) if value else value


def options(args) -> systemd.Options:
    from plem_runtime.description.package_path import builtin_root
    from plem_runtime.launch.arguments import from_bringup, parse
    from plem_runtime.launch.bringups import registry
    from plem_runtime.launch.resolve import resolve
    from plem_runtime.cli.launch_run import split_arguments, bringup_for

    flags, ros, positional = split_arguments(list(args.extra))
    if flags:
        raise UsageError(f"plem systemd: {flags[0]} is not for the unit",
                         what="plem-launch's name:=value arguments and the unit options",
                         why=f"'{flags[0]}' is a plem-launch option",
                         how="Drop it; run `plem systemd generate --help`")
    if positional and Path(positional[-1]).exists():  # a unit has its own working directory
        positional = [*positional[:-1], _absolute(positional[-1])]
    base = from_bringup(bringup_for(positional), registry())
    argv: list[str] = list(positional)
    for token in ros:
        name, _, value = token.partition(":=")
        if name in systemd.PATH_ARGS or (name == "description_package" and "/" in value):
            token = f"{name}:={_absolute(value)}"
        argv.append(token)
    launch_args = parse(argv[len(positional):], base)
    plan = resolve(launch_args, create_folder=False).plan
    systemd.check_names(plan.robot_name)
    package_path = [p for p in os.environ.get("PLEM_PACKAGE_PATH", "").split(":") if p]
    pkg_dir = Path(plan.package_path).resolve()
    try:
        builtin = pkg_dir.is_relative_to(builtin_root().resolve())
    except (TypeError, ValueError):
        builtin = False
    if not builtin and str(pkg_dir.parent) not in package_path:
        package_path.insert(0, str(pkg_dir.parent))
    from plem_runtime.plan import load_config
    from plem_runtime.rt.driver_config import RtDriverConfig
    from plem_runtime.launch.restart_policy import plan_policy

    rt = load_config(RtDriverConfig, plan.component("rt_driver").params, where="rt_driver")
    enabled = [c for c in plan.components.values() if c.enabled]
    components = [c.name for c in enabled]
    # the supervisor's own policies (the RT driver's stop timeout covers its category-1 stop)
    stops = {c.name: plan_policy(plan, c.name).stop_timeout for c in enabled}
    return systemd.Options(
        robot=plan.robot_name, launch=systemd.find_launch(), argv=argv,
        components=components, stop_timeouts=stops,
        after={c.name: [d for d in c.after if d in components] for c in enabled},
        realtime={c.name: c.realtime for c in enabled},
        package_path=[_absolute(p) for p in package_path], user_mode=args.user,
        per_component=args.per_component, user=args.user_name, group=args.group,
        working_directory=_absolute(args.working_directory) if args.working_directory
        else None, cpu_affinity=args.cpu_affinity,
        rt_priority=max(1, rt.sched_priority), watchdog_sec=args.watchdog_sec)


def _checked(units: dict[str, str], user: bool) -> bool:
    """Verify the units in a staging folder first: nothing is written when they fail.
    Returns False when systemd-analyze is missing (not verified)."""
    with tempfile.TemporaryDirectory() as tmp:
        staged = systemd.write_all(units, Path(tmp))
        problems = verify(staged, user=user)
    if problems:
        raise PlemError("The units do not verify; nothing was written",
                        what="systemd-analyze verify without warnings",
                        why="; ".join(p.split("/")[-1] for p in problems),
                        how="Fix what systemd names (a user or group that does not exist, "
                            "a special user such as nobody, a bad --cpu-affinity); if it is "
                            "none of those, report it as a bug")
    return problems is not None


def _next_steps(opts: systemd.Options, user: bool) -> list[str]:
    ctl = "systemctl --user" if user else "systemctl"
    main = f"plem-{opts.robot}.target" if opts.per_component else f"plem-{opts.robot}.service"
    logs = f"plem-{opts.robot}*" if opts.per_component else main
    return [f"{ctl} daemon-reload", f"{ctl} enable --now {main}",
            f"journalctl{' --user' if user else ''} -u '{logs}' -f"]


def run_generate(args) -> int:
    opts = options(args)
    units = systemd.generate(opts)
    verified = _checked(units, args.user)
    written = systemd.write_all(units, Path(args.output))
    for path in written:
        print(f"wrote {path}")
    print(f"verified: systemd-analyze verify reports nothing for {len(written)} unit(s)"
          if verified else "not verified: systemd-analyze is not installed")
    print(f"install with `plem systemd install` and the same arguments (or copy them to "
          f"{systemd.unit_dir(args.user)}), then:")
    for line in _next_steps(opts, args.user):
        print(f"  {line}")
    return 0


def verify(paths: list[Path], user: bool = False) -> list[str] | None:
    """Warnings of ``systemd-analyze verify`` (an empty list: clean); None if it is missing.
    It exits 0 on unknown keys and bad values and only warns, so every line of its output
    counts."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        return None
    units = sorted(str(p) for p in paths if p.suffix in (".service", ".target"))
    env = dict(os.environ, SYSTEMD_LOG_COLOR="0", SYSTEMD_LOG_LEVEL="notice")
    # unit files refer to each other by name: verify them together, from one folder
    with tempfile.TemporaryDirectory() as tmp:
        copies = []
        for u in units:
            dst = Path(tmp) / Path(u).name
            shutil.copyfile(u, dst)
            copies.append(str(dst))
        cmd = [tool, *(["--user"] if user else []), "verify", "--man=no", *copies]
        env["SYSTEMD_UNIT_PATH"] = f"{tmp}:"
        if user and not os.environ.get("XDG_RUNTIME_DIR"):
            # a user manager needs a runtime folder, even offline (no login session here)
            runtime = Path(tmp) / "runtime"
            runtime.mkdir(mode=0o700)
            env["XDG_RUNTIME_DIR"] = str(runtime)
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    lines = [ln.strip() for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    if r.returncode != 0 and not lines:
        lines = [f"systemd-analyze exited with {r.returncode}"]
    return lines


def run_verify(args) -> int:
    paths: list[Path] = []
    for p in map(Path, args.paths):
        if p.is_dir():
            paths += sorted(x for x in p.iterdir() if x.suffix in (".service", ".target"))
        elif p.is_file():
            paths.append(p)
        else:
            raise UsageError(f"{p} does not exist", what="Unit files or folders of them",
                             why="No such file", how="Give the --output of generate")
    problems = verify(paths, user=args.user)
    if problems is None:
        raise PlemError("systemd-analyze is not installed", what="systemd-analyze",
                        why="It is part of systemd", how="apt install systemd")
    for line in problems:
        print(line)
    if problems:
        print(f"FAILED: {len(problems)} warning(s) for {len(paths)} unit(s)")
        return int(ExitCode.FAILURE)
    print(f"ok: {len(paths)} unit(s) verify clean")
    return 0


def run_install(args) -> int:
    opts = options(args)
    units = systemd.generate(opts)
    root = Path(args.root).resolve() if args.root else None
    folder = systemd.unit_dir(args.user, root)
    _checked(units, args.user)
    if (args.enable or args.start) and root is not None:
        raise UsageError("--enable/--start with --root", what="An install into / to enable",
                         why="systemctl acts on the running system, not on --root",
                         how="Drop --enable/--start, or --root")
    if (args.enable or args.start) and not systemd.systemd_running():
        raise PlemError("systemd is not running here: nothing was installed",
                        what="A system booted with systemd (/run/systemd/system) for "
                             "--enable/--start",
                        why="PID 1 is not systemd (a container?)",
                        how="Install without --enable/--start, then run the systemctl "
                            "commands on the robot's host")
    written = systemd.write_all(units, folder)
    for path in written:
        print(f"installed {path}")
    main = f"plem-{opts.robot}.target" if opts.per_component else f"plem-{opts.robot}.service"
    ctl = ["systemctl", *(["--user"] if args.user else [])]
    commands = [[*ctl, "daemon-reload"]]
    if args.enable:
        commands.append([*ctl, "enable", main])
    if args.start:
        commands.append([*ctl, "start", main])
    print("next:")
    for line in _next_steps(opts, args.user):
        print(f"  {line}")
    if not (args.enable or args.start):
        return 0
    for cmd in commands:
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise PlemError(f"{' '.join(cmd)} failed", what="systemctl to succeed",
                            why=(r.stderr or r.stdout).strip(), how="See systemctl's message")
        print(f"ran: {' '.join(cmd)}")
    return 0
