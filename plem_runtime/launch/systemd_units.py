"""systemd units for a robot: what ``plem-launch`` would start with the same arguments.

The units are rendered from the templates in ``bringup/templates/`` (``plem.service.in``,
``plem.target.in``, and the hardening blocks ``hardening.conf`` and ``hardening-user.conf``);
this module fills in what depends on the robot and the options. Two layouts:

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

Every unit has ``RestartPreventExitStatus=78``: a component (or a launch) that a
configuration error stopped exits 78 (``ExitCode.CONFIG``, sysexits' EX_CONFIG), and systemd
does not restart what a restart cannot fix (plem_runtime.launch.restart_policy).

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
from plem_runtime.launch.arguments import DECLARED, PATH
from plem_runtime.launch.bringups import render_template
from plem_runtime.launch.restart_policy import RestartPolicy

#: Launch arguments whose values are paths: made absolute, since a unit has its own cwd.
PATH_ARGS = tuple(a.name for a in DECLARED.values() if a.type is PATH)
WATCHDOG_SEC = 20  # the supervisor pings every 10 s while every component is running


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
    #: Per component: the enabled components it starts after (After= and Wants=), from the
    #: component registry through the plan.
    after: dict[str, list[str]] = field(default_factory=dict)
    #: Per component: "loop" (LimitRTPRIO, LimitMEMLOCK, CPUAffinity), "priority"
    #: (LimitRTPRIO) or "".
    realtime: dict[str, str] = field(default_factory=dict)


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
    """Long enough for the shutdown of ``parts``, which stop at once (the RT driver's
    category-1 stop first): each may take its stop_timeout after SIGINT and again after
    SIGTERM (the RT driver's covers its stop_time_bound); 15 s for the router and the rest."""
    default = RestartPolicy().stop_timeout
    return int(max((2 * opts.stop_timeouts.get(p, default) for p in parts), default=0) + 15)


def _service_extra(opts: Options, parts: list[str]) -> str:
    """The [Service] lines that depend on the options: environment, user, limits."""
    kinds = {opts.realtime.get(p, "") for p in parts}
    lines = []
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
    if "loop" in kinds:
        lines += ["# the RT driver: SCHED_FIFO and mlockall",
                  f"LimitRTPRIO={opts.rt_priority}",
                  "LimitMEMLOCK=infinity"]
        if opts.cpu_affinity:
            lines.append(f"CPUAffinity={opts.cpu_affinity}")
    elif "priority" in kinds:
        lines += ["# the controller manager's loop asks for SCHED_FIFO 50 (thread_priority)",
                  f"LimitRTPRIO={opts.rt_priority}"]
    return "".join(line + "\n" for line in lines)


def _wanted_by(opts: Options) -> str:
    return "default.target" if opts.user_mode else "multi-user.target"


def _service(opts: Options, *, description: str, parts: list[str], only: str | None,
             identifier: str, unit_extra: list[str] = (), wanted_by: str | None = None) -> str:
    """One service unit from bringup/templates/plem.service.in."""
    return render_template(
        "plem.service.in", robot=opts.robot, description=description,
        # a user manager has no network-online.target
        network="" if opts.user_mode else
        "After=network-online.target\nWants=network-online.target\n",
        unit_extra="".join(line + "\n" for line in unit_extra),
        watchdog_sec=str(opts.watchdog_sec), stop_sec=str(_stop_sec(opts, parts)),
        service_extra=_service_extra(opts, parts),
        hardening=render_template("hardening-user.conf" if opts.user_mode
                                  else "hardening.conf"),
        exec_start=_exec(opts, only), identifier=identifier,
        wanted_by=wanted_by or _wanted_by(opts))


def single_unit(opts: Options) -> dict[str, str]:
    text = _service(opts, description=f"PLEM Runtime: robot {opts.robot} "
                                      f"({', '.join(opts.components) or 'router only'})",
                    parts=opts.components, only=None, identifier=f"plem-{opts.robot}")
    return {f"plem-{opts.robot}.service": text}


def per_component_units(opts: Options) -> dict[str, str]:
    r = opts.robot
    target = f"plem-{r}.target"
    router = f"plem-{r}-router.service"
    names = [router] + [f"plem-{r}-{c}.service" for c in opts.components]
    units = {target: render_template("plem.target.in", robot=r, units=" ".join(names),
                                     wanted_by=_wanted_by(opts))}
    units[router] = _service(opts, description=f"PLEM Runtime: robot {r}, Zenoh router",
                             parts=[], only="router", identifier=f"plem-{r}-router",
                             unit_extra=[f"PartOf={target}"], wanted_by=target)
    for comp in opts.components:
        deps = [f"plem-{r}-{d}.service" for d in opts.after.get(comp, [])
                if d in opts.components]
        extra = [f"PartOf={target}",
                 "# every component talks through the router: it stops and starts with it",
                 f"Requires={router}",
                 f"After={router}"]
        if deps:
            extra += ["# started with these, and waits for them in its own process (as "
                      "start:=parallel). No After=:",
                      "# systemd stops in the reverse of After=, and the RT driver's "
                      "category-1 stop must not wait",
                      "# for a busy or hung component. Not Requires=: the controller manager "
                      "holds and",
                      "# re-attaches when the driver restarts",
                      f"Wants={' '.join(deps)}"]
        units[f"plem-{r}-{comp}.service"] = _service(
            opts, description=f"PLEM Runtime: robot {r}, {comp}", parts=[comp], only=comp,
            identifier=f"plem-{r}-{comp}", unit_extra=extra, wanted_by=target)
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


__all__ = ["Options", "generate", "write_all", "find_launch", "unit_dir"]
