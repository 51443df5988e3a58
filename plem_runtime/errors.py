"""Errors a user can cause, printed in the spec's WHAT/WHY/HOW format.

Every error a user can reach derives from :class:`PlemError`. Command-line entry points catch
it, print :meth:`PlemError.render` to stderr and exit with :attr:`PlemError.exit_code`, so a
user never sees a traceback for something they can fix.

A component (plem_runtime.launch.node_runtime) that a PlemError ends exits with
:attr:`ExitCode.CONFIG` (78, sysexits' EX_CONFIG): a restart cannot fix what the user must,
so the supervisor fails it at once and systemd's ``RestartPreventExitStatus=78`` does not
restart its unit. An error a restart may clear (the bus not reachable yet, a port another
process holds) says so with ``restart_heals=True`` and ends the component with exit 1.

    PlemError                      base: title + WHAT/WHY/HOW + optional file/line/code
     ├── UsageError                a bad command line or argument (exit 2)
     ├── PackageNotFoundError      a package name the package path does not know
     ├── DescriptionError          a description package that cannot be loaded
     │    └── (carries the findings of plem_runtime.description.findings)
     ├── ConfigError               a config file with a bad key or value (file, key path, value)
     ├── IpcError                  shared memory: DOF or layout mismatch, a segment in use
     ├── ComponentError            a component that cannot start (missing node, bad plugin)
     └── ZenohError                the bus cannot be opened with the given endpoints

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


class PlemError(Exception):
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


class PackageNotFoundError(PlemError):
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
    restart_heals = True  # the router may come up, the network come back


def report_and_exit_code(err: PlemError, stream=None) -> int:
    """Print ``err`` for a user and return the exit code to use."""
    print(err.render(), file=stream or sys.stderr)
    return int(err.exit_code)
