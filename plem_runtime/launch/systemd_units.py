"""systemd units for a robot: what ``plem-launch`` would start with the same arguments.

Two layouts:

* **one unit** (default), ``plem-<robot>.service``: ``Type=notify`` running ``plem-launch``.
  The supervisor keeps the components up (restarts, back-off, ordered shutdown) and tells
  systemd ``READY=1`` when every component is running, and ``WATCHDOG=1`` at half of
  ``WatchdogSec`` while they all are. A component that stays down (a crash loop, a hang it
  cannot clear) stops the pings, and systemd restarts the whole stack. Choose it unless you
  have a reason not to: one ``systemctl`` name, one journal identifier, the supervisor's
  ordering and the shutdown it was tested with.
* **per component** (``--per-component``): ``plem-<robot>-router.service`` for this host's
  Zenoh router and ``plem-<robot>-<component>.service`` for each component
  (``plem-launch --only=<part>``), grouped under ``plem-<robot>.target``. systemd restarts
  single components, and sites can give each its own limits, CPUs and drop-ins. Choose it
  when an operations team already manages per-service restarts and alarms in systemd.

The RT driver's unit (or the single unit) gets ``LimitRTPRIO`` and ``LimitMEMLOCK=infinity``
so that the loop can take SCHED_FIFO and lock its memory, and ``CPUAffinity`` when given.
The controller manager's own unit gets ``LimitRTPRIO`` too (its loop asks for SCHED_FIFO 50,
as ros2_control_node does), but not the RT driver's CPU.
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

from plem_runtime import atomicio
from plem_runtime.errors import PlemError, UsageError
from plem_runtime.launch.launch_file import COMPONENTS

#: Launch arguments whose values are paths: made absolute, since a unit has its own cwd.
PATH_ARGS = ("urdf_file", "srdf_file", "zenoh_config", "zenoh_security")
WATCHDOG_SEC = 20  # the supervisor pings every 10 s while every component is running
#: Per component: what it needs before it (After= and Wants=).
DEPENDS = {"rt_driver": [], "controller_manager": ["rt_driver"],
           "planner": ["rt_driver", "controller_manager"],
           "bridge": ["rt_driver", "controller_manager"],
           "ai_server": ["rt_driver", "controller_manager"]}


@dataclass
class Options:
    robot: str
    launch: str  # the absolute path of plem-launch
    argv: list[str]  # the launch arguments, as given (paths made absolute)
    components: list[str]  # enabled, in start order
    package_path: list[str] = field(default_factory=list)
    user_mode: bool = False
    per_component: bool = False
    user: str | None = None
    group: str | None = None
    working_directory: str | None = None
    cpu_affinity: str | None = None
    rt_priority: int = 80
    #: Per component: the supervisor's stop_timeout (s, waited after SIGINT and again after
    #: SIGTERM), from its restart policy and the launch file's overrides.
    stop_timeouts: dict[str, float] = field(default_factory=dict)
    watchdog_sec: int = WATCHDOG_SEC
    environment: dict[str, str] = field(default_factory=dict)


def find_launch() -> str:
    """The installed plem-launch, by absolute path (the one beside this interpreter first)."""
    here = Path(sys.executable).parent / "plem-launch"
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    found = shutil.which("plem-launch")
    if found:
        return str(Path(found).resolve())
    raise PlemError("plem-launch is not installed", what="The plem-launch command on PATH",
                    why="Neither beside this Python nor on PATH",
                    how="pip install plem-runtime (into the environment the units will use)")


def _quote(arg: str) -> str:
    """One ExecStart word: quoted when it holds anything systemd would split or expand."""
    if arg and all(c.isalnum() or c in "-_./:=,@+" for c in arg):
        return arg.replace("%", "%%")
    return '"' + arg.replace("\\", "\\\\").replace('"', '\\"').replace("%", "%%") \
        .replace("$", "$$") + '"'


def _exec(opts: Options, only: str | None) -> str:
    words = [opts.launch, *(["--only=" + only] if only else []), *opts.argv]
    return " ".join(_quote(w) for w in words)


def _stop_sec(opts: Options, parts: list[str]) -> int:
    """Long enough for the ordered shutdown of ``parts``: each may take its stop_timeout
    after SIGINT and again after SIGTERM; 15 s for the router and the rest."""
    return int(sum(2 * opts.stop_timeouts.get(p, 5.0) for p in parts) + 15)


def _common_service(opts: Options, lines: list[str], *, rt: bool, parts: list[str]) -> None:
    lines += ["[Service]",
              "Type=notify",
              "# only the supervisor (plem-launch) may notify; the components never do",
              "NotifyAccess=main",
              f"WatchdogSec={opts.watchdog_sec}",
              "Restart=on-failure",
              "RestartSec=2",
              "TimeoutStartSec=120",
              "# the supervisor stops its components in reverse order, each SIGINT, SIGTERM "
              "and SIGKILL",
              f"TimeoutStopSec={_stop_sec(opts, parts)}",
              "# SIGTERM to the supervisor only, so its shutdown order holds; SIGKILL to what "
              "is left",
              "KillMode=mixed"]
    env = dict(opts.environment)
    env.setdefault("PYTHONUNBUFFERED", "1")
    if opts.package_path:
        env["PLEM_PACKAGE_PATH"] = ":".join(opts.package_path)
    for k, v in env.items():
        lines.append(f"Environment={_quote(f'{k}={v}')}")
    if opts.working_directory:
        lines.append(f"WorkingDirectory={opts.working_directory}")
    if opts.user and not opts.user_mode:
        lines.append(f"User={opts.user}")
    if opts.group and not opts.user_mode:
        lines.append(f"Group={opts.group}")
    if rt:
        lines += ["# the RT driver: SCHED_FIFO and mlockall",
                  f"LimitRTPRIO={opts.rt_priority}",
                  "LimitMEMLOCK=infinity"]
        if opts.cpu_affinity:
            lines.append(f"CPUAffinity={opts.cpu_affinity}")
    elif parts == ["controller_manager"]:
        lines += ["# the controller manager's loop asks for SCHED_FIFO 50 (thread_priority)",
                  f"LimitRTPRIO={opts.rt_priority}"]
    lines += HARDENING_USER if opts.user_mode else HARDENING


#: Hardening that keeps shared memory (/dev/shm) and real-time scheduling working.
HARDENING = [
    "# hardening",
    "NoNewPrivileges=yes",
    "ProtectSystem=full",
    "ProtectHome=read-only",
    "ProtectKernelTunables=yes",
    "ProtectKernelModules=yes",
    "ProtectKernelLogs=yes",
    "ProtectControlGroups=yes",
    "ProtectClock=yes",
    "ProtectHostname=yes",
    "RestrictSUIDSGID=yes",
    "RestrictNamespaces=yes",
    "LockPersonality=yes",
    "UMask=0027",
    "# left out on purpose:",
    "#  PrivateTmp=      the launch folder /tmp/wim_launch_<ts>/ is for people to read",
    "#  PrivateDevices=  a private /dev has its own /dev/shm (units could not share the",
    "#                   robot's segment) and hides the devices of real hardware",
    "#  RestrictRealtime= the RT driver needs SCHED_FIFO",
    "#  MemoryDenyWriteExecute= breaks Python extension modules that map code (cffi)",
    "#  SystemCallFilter= @system-service lacks sched_setscheduler and mlockall",
    "#  RestrictAddressFamilies= fieldbus backends may need AF_PACKET or AF_CAN",
    "#  ProtectSystem=strict  needs ReadWritePaths for every backend's files; full",
    "#                   keeps /usr, /boot and /etc read-only",
]
#: A user manager cannot set up most mount namespaces without privileges.
HARDENING_USER = [
    "# hardening (a user unit: only what a user manager can apply)",
    "NoNewPrivileges=yes",
    "RestrictSUIDSGID=yes",
    "LockPersonality=yes",
    "UMask=0027",
    "# left out: ProtectSystem=, ProtectHome=, ProtectKernel*= need a mount namespace,",
    "# which a user manager sets up only with unprivileged user namespaces; RestrictRealtime=",
    "# and PrivateDevices= as in system units (SCHED_FIFO, /dev/shm)",
]


def _install(opts: Options, lines: list[str], wanted_by: str | None = None) -> None:
    lines += ["", "[Install]",
              f"WantedBy={wanted_by or ('default.target' if opts.user_mode else 'multi-user.target')}"]


def _head(opts: Options, description: str) -> list[str]:
    return [f"# Generated by `plem systemd generate` for robot '{opts.robot}'; regenerate "
            f"rather than edit (drop-ins go in <unit>.d/).",
            "[Unit]",
            f"Description={description}",
            "Documentation=https://pypi.org/project/plem-runtime/",
            *([] if opts.user_mode else  # a user manager has no network-online.target
              ["After=network-online.target", "Wants=network-online.target"]),
            "StartLimitIntervalSec=300",
            "StartLimitBurst=5"]


def single_unit(opts: Options) -> dict[str, str]:
    lines = _head(opts, f"PLEM Runtime: robot {opts.robot} "
                        f"({', '.join(opts.components) or 'router only'})")
    lines.append("")
    _common_service(opts, lines, rt="rt_driver" in opts.components, parts=opts.components)
    lines += [f"ExecStart={_exec(opts, None)}",
              f"SyslogIdentifier=plem-{opts.robot}"]
    _install(opts, lines)
    return {f"plem-{opts.robot}.service": "\n".join(lines) + "\n"}


def per_component_units(opts: Options) -> dict[str, str]:
    r = opts.robot
    target = f"plem-{r}.target"
    router = f"plem-{r}-router.service"
    units: dict[str, str] = {}
    names = [router] + [f"plem-{r}-{c}.service" for c in opts.components]
    units[target] = "\n".join([
        f"# Generated by `plem systemd generate --per-component` for robot '{r}'.",
        "[Unit]",
        f"Description=PLEM Runtime: robot {r} (one unit per component)",
        f"Wants={' '.join(names)}",
        f"After={' '.join(names)}",
        "", "[Install]",
        f"WantedBy={'default.target' if opts.user_mode else 'multi-user.target'}"]) + "\n"
    lines = _head(opts, f"PLEM Runtime: robot {r}, Zenoh router")
    lines += [f"PartOf={target}", ""]
    _common_service(opts, lines, rt=False, parts=[])
    lines += [f"ExecStart={_exec(opts, 'router')}", f"SyslogIdentifier=plem-{r}-router"]
    _install(opts, lines, target)
    units[router] = "\n".join(lines) + "\n"
    for comp in opts.components:
        deps = [f"plem-{r}-{d}.service" for d in DEPENDS[comp] if d in opts.components]
        lines = _head(opts, f"PLEM Runtime: robot {r}, {comp}")
        lines += [f"PartOf={target}",
                  "# every component talks through the router: it stops and starts with it",
                  f"Requires={router}",
                  f"After={' '.join([router, *deps])}"]
        if deps:
            lines += ["# start after these (Type=notify: once they are ready), but do not stop "
                      "with them:",
                      "# the controller manager holds and re-attaches when the driver restarts",
                      f"Wants={' '.join(deps)}"]
        lines.append("")
        _common_service(opts, lines, rt=comp == "rt_driver", parts=[comp])
        lines += [f"ExecStart={_exec(opts, comp)}", f"SyslogIdentifier=plem-{r}-{comp}"]
        _install(opts, lines, target)
        units[f"plem-{r}-{comp}.service"] = "\n".join(lines) + "\n"
    return units


def generate(opts: Options) -> dict[str, str]:
    return per_component_units(opts) if opts.per_component else single_unit(opts)


def unit_dir(user_mode: bool, root: Path | None = None) -> Path:
    if user_mode:
        base = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
        path = base / "systemd" / "user"
        if root is not None:
            path = root / path.relative_to(path.anchor)
        return path
    return (root or Path("/")) / "etc" / "systemd" / "system"


def write_all(units: dict[str, str], folder: Path) -> list[Path]:
    """Write every unit or none (:func:`plem_runtime.atomicio.write_all`)."""
    try:
        return atomicio.write_all({name: (text, 0o644) for name, text in units.items()},
                                  folder)
    except OSError as exc:
        raise PlemError(f"Cannot write the units into {folder}", what="A writable unit folder",
                        why=exc.strerror or str(exc),
                        how="Run as root for /etc/systemd/system, or use --user; nothing "
                            "was changed") from None


def systemd_running() -> bool:
    return Path("/run/systemd/system").is_dir()


def check_names(robot: str) -> None:
    if not all(c.isalnum() or c in "-_." for c in robot):
        raise UsageError(f"robot name '{robot}' cannot name a unit",
                         what="Letters, digits, '-', '_' and '.'",
                         why="It becomes plem-<robot>.service", how="Give robot_name:=")


__all__ = ["Options", "generate", "write_all", "find_launch", "unit_dir", "COMPONENTS"]
