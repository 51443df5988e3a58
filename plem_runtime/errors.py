"""Errors a user can cause, printed in the spec's WHAT/WHY/HOW format.

Every error a user can reach derives from :class:`PlemError`. Command-line entry points catch
it, print :meth:`PlemError.render` to stderr and exit with :attr:`PlemError.exit_code`, so a
user never sees a traceback for something they can fix.

A component (plem_runtime.launch.node_runtime) that a PlemError ends exits with
:attr:`ExitCode.CONFIG` (78, sysexits' EX_CONFIG): a restart cannot fix what the user must,
so the supervisor fails it at once and systemd's ``RestartPreventExitStatus=78`` does not
restart its unit. An error a restart may clear (the bus not reachable yet, a port another
process holds) says so with ``restart_heals=True`` and ends the component with exit 1.

Every exception that leaves the module raising it derives from :class:`PlemException`,
arranged by what the caller can do about it (as httpx arranges its errors); one that never
leaves its module is private (``_Name``). A test walks the source and checks this tree::

    PlemException                  root: everything the runtime raises on purpose
     ├── PlemError                 WHAT/WHY/HOW for a user: printed, never a traceback
     │    ├── UsageError           a bad command line or argument (exit 2)
     │    ├── NotFoundError        a name nothing answers to: a controller, a robot's samples
     │    │    └── PackageNotFoundError   a package name the package path does not know
     │    ├── DescriptionError     a description package that cannot be loaded (its findings)
     │    │    └── XacroError      (description.xacro_expand) xacro cannot expand it
     │    ├── ConfigError          a config file with a bad key or value (file, key path, value)
     │    ├── IpcError             shared memory: DOF or layout mismatch, a segment in use
     │    ├── ComponentError       a component that cannot start (missing node, bad plugin)
     │    └── ZenohError           the bus: it cannot be opened with the given endpoints
     │         ├── BusTimeout      nothing answered in time: is it up, may I, retry
     │         └── RequestRefused  the service answered no: change the request (``reason``)
     ├── InvalidInput              a value the library refuses: the caller changes it, and
     │    │                        turns it into a reply, a finding or a PlemError
     │    ├── MalformedFile        a file that does not parse: becomes a finding with its line
     │    │    ├── UrdfError (description.urdf_model), SrdfError (description.srdf)
     │    │    └── XmlSyntaxError (description.xmlparse), YamlLoadError (description.yamlio)
     │    ├── TrajectoryError      (control.trajectory) a goal the controller refuses (``code``)
     │    ├── PlanError            (motion.planning) no plan for the goal (``code``, ``reason``)
     │    ├── ArrayError           (ai.arrays) bytes that are not the array they describe
 │    ├── MeshConversionError  (sim.mesh_convert) a mesh trimesh cannot convert to OBJ
     │    └── ConversionError      (ros2.conversions) a ROS message that has no Zenoh shape
     ├── FileNotRead               a file refused before it was read
     │    ├── FileRefused          (description.bounded_read) not regular, or over its cap
     │    ├── UntrustedFile        (trusted_files) not this user's, or not private (an OSError)
     │    └── FileTooLarge         (bridge.web_files) above the web server's cap (an OSError)
     └── RuntimeFault              a part failed while running: log it, stop the motion, restart
          ├── HardwareError        (control.hardware) a plugin's read or write failed
          ├── BackendError         (rt.backends) the RT backend cannot read or write
          ├── OtgError             (rt.otg) Ruckig could not plan (``code``)
          ├── PolicyError          (ai.policies) a policy could not answer
          ├── OpenpiError          (ai.openpi) an openpi server broke the protocol
          └── ForkServerError      (launch.fork_server) the server is gone: spawn directly

Each subclass of InvalidInput, FileNotRead and RuntimeFault keeps the builtin base it always
had (``ValueError``, ``OSError``, ``RuntimeError``), so a caller's ``except ValueError`` still
holds; only PlemError renders WHAT/WHY/HOW and ends a component with exit 78.

The printed form (spec, "Error Message Format")::

    ERROR: No URDF file found in package 'my_robot_description'
      WHAT: Auto-discovery expected exactly one .urdf.xacro file in urdf/ directory
      WHY: Found 0 matching files
      HOW: Create urdf/my_robot.urdf.xacro or use urdf_file:=/path launch argument
"""

from __future__ import annotations

import enum
import sys
from pathlib import Path
from typing import Sequence


class ExitCode(enum.IntEnum):
    """Process exit codes shared by every command."""

    OK = 0
    #: The command ran and found errors (validation errors, a failed launch, a skipped file).
    FAILURE = 1
    #: The command line or an argument was wrong; nothing was done.
    USAGE = 2
    #: Done, but some files were kept because they differ (plem create-description).
    SKIPPED = 3
    #: A component stopped by a configuration error that a restart cannot fix (EX_CONFIG of
    #: sysexits.h, systemd's RestartPreventExitStatus=): never restarted.
    CONFIG = 78
    #: Interrupted by SIGINT (128 + 2), as a shell reports it.
    INTERRUPTED = 130


def format_block(
    severity: str,
    title: str,
    what: str,
    why: str,
    how: str,
    *,
    file: str | None = None,
    line: int | None = None,
    code: str | None = None,
) -> str:
    """Render one finding or error in the spec's format.

    ``severity`` is ``ERROR`` or ``WARNING``. The location and the stable code, when known,
    are appended as ``  WHERE: file:line`` and ``  CODE: PLEMnnn`` lines so the first four
    lines stay exactly the spec's.
    """
    lines = [f"{severity}: {title}", f"  WHAT: {what}", f"  WHY: {why}", f"  HOW: {how}"]
    if file:
        lines.append(f"  WHERE: {file}:{line}" if line else f"  WHERE: {file}")
    if code:
        lines.append(f"  CODE: {code}")
    return "\n".join(lines)


class PlemException(Exception):
    """The root of every exception the runtime raises on purpose (the tree above)."""


class PlemError(PlemException):
    """An error the user can fix: one line, then what was expected, what was found, and how
    to fix it."""

    exit_code: int = ExitCode.FAILURE
    #: Whether restarting the component it ended may clear it (the supervisor restarts it
    #: then); otherwise it is a configuration error, and the component exits ExitCode.CONFIG.
    restart_heals: bool = False

    def __init__(
        self,
        title: str,
        *,
        what: str,
        why: str,
        how: str,
        file: str | Path | None = None,
        line: int | None = None,
        code: str | None = None,
        restart_heals: bool | None = None,
    ) -> None:
        super().__init__(title)
        if restart_heals is not None:
            self.restart_heals = restart_heals
        self.title = title
        self.what = what
        self.why = why
        self.how = how
        self.file = str(file) if file is not None else None
        self.line = line
        self.code = code

    def render(self) -> str:
        return format_block(
            "ERROR", self.title, self.what, self.why, self.how,
            file=self.file, line=self.line, code=self.code,
        )

    def to_dict(self) -> dict:
        return {
            "severity": "error", "code": self.code, "title": self.title, "what": self.what,
            "why": self.why, "how": self.how, "file": self.file, "line": self.line,
        }

    def __str__(self) -> str:
        return self.render()


class UsageError(PlemError):
    exit_code = ExitCode.USAGE


class NotFoundError(PlemError):
    """A name that nothing answers to: a controller the robot does not run, a robot that
    publishes nothing. The caller checks the name (``plem list``)."""


class PackageNotFoundError(NotFoundError):
    pass


class DescriptionError(PlemError):
    """A description package that cannot be used. ``findings`` holds every error found, so
    a caller can print all of them, not only the first."""

    def __init__(self, title: str, *, findings: Sequence = (), **kw) -> None:
        super().__init__(title, **kw)
        self.findings = list(findings)

    #: Errors printed at most (a package of 10,000 joints has 20,001): the rest counted,
    #: and ``plem validate-description`` named to see them.
    max_shown = 20

    def render(self) -> str:
        # a finding's severity is an Enum of plem_runtime.description.findings, which
        # imports this module: compared by name, so the core imports no part
        errors = [f for f in self.findings if f.severity.name == "ERROR"]
        if not errors:
            return super().render()
        first: dict = {}
        for i, f in enumerate(errors):  # the first of each code is always shown
            first.setdefault(f.code, i)
        shown = set(list(first.values())[:self.max_shown])
        for i in range(len(errors)):
            if len(shown) >= self.max_shown:
                break
            shown.add(i)
        out = [f.render() for i, f in enumerate(errors) if i in shown]
        if len(errors) > self.max_shown:
            more = len(errors) - self.max_shown
            out.append(f"... and {more} more error{'s' * (more != 1)} not shown: `plem "
                       "validate-description <package> --max-findings 0` prints them all")
        return "\n".join(out)


class ConfigError(PlemError):
    pass


class IpcError(PlemError):
    pass


class ComponentError(PlemError):
    pass


class ZenohError(PlemError):
    """The bus: it cannot be opened (the endpoints, the router), or a request failed. The
    base of the two things a request can meet, which a caller handles apart."""

    restart_heals = True  # the router may come up, the network come back


class BusTimeout(ZenohError):
    """Nothing answered in time: the component is not up, the caller may not send (denied by
    the access rules, which look the same), or it was slower than the timeout."""


class RequestRefused(ZenohError):
    """The service answered with an error: the request must change. ``reason`` is its
    answer, as sent."""

    def __init__(self, title: str, *, reason: str, **kw) -> None:
        super().__init__(title, why=reason, **kw)
        self.reason = reason


class InvalidInput(PlemException):
    """A value the library refuses; the caller changes it. Library code raises it with one
    message (``str()``); its caller turns it into a reply, a finding or a PlemError."""


class MalformedFile(InvalidInput):
    """A file that does not parse; its caller makes it a finding naming the file and line."""


class FileNotRead(PlemException):
    """A file refused before it was read (not a regular file, over a cap, not private)."""


class RuntimeFault(PlemException):
    """A part failed while running (the hardware, a solver, a policy, a helper process): the
    caller logs it, stops the motion it drove, and may restart."""


def report_and_exit_code(err: PlemError, stream=None) -> int:
    """Print ``err`` for a user and return the exit code to use."""
    print(err.render(), file=stream or sys.stderr)
    return int(err.exit_code)
