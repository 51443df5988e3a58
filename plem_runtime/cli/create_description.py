"""``plem create-description``: a complete description package in one command, safe to re-run.

    plem create-description --name my_robot --dof 6 --with-moveit
    plem create-description --name my_robot --dof 7 --no-launch --output ~/ws/src
    plem create-description                      # interactive: asks for what is missing

It writes ``<output>/<name>_description/`` following the spec's Package Structure
Convention; the result passes ``plem validate-description`` with zero findings.

Re-running never loses work: an identical file is left alone (``unchanged``); a file that
differs from what would be generated is kept (``skipped``) unless ``--force``, and ``--diff``
shows the differences. ``--force`` overwrites only the files this tool generates; it never
deletes anything. Every write is atomic.

Exit codes: 0 done; 2 bad usage (nothing written); 3 done, but some files were skipped
because they differ (your edits were kept); 1 a write failed.
"""

from __future__ import annotations

import difflib
import os
import re
import select
import sys
import tempfile
from pathlib import Path

from plem_runtime.atomicio import remove_stale_temporaries, write_atomic
from plem_runtime.description.builtin_robots import builtin_specs
from plem_runtime.errors import ExitCode, PlemError, UsageError
from plem_runtime.launch.bringups import render_template
from plem_runtime.supported_dofs import SUPPORTED_DOFS
from plem_runtime.description.scaffold import generic_arm, render

#: Exit code when files were skipped because they differ from the generated ones.
EXIT_SKIPPED = int(ExitCode.SKIPPED)
#: How long a non-terminal stdin may stay silent before interactive mode gives up (s);
#: PLEM_PROMPT_TIMEOUT overrides it.
ANSWER_TIMEOUT = 10.0
MAX_ATTEMPTS = 5
NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "create-description", help="scaffold a complete description package",
        description="Scaffold <output>/<name>_description/ (URDF xacro, ros2_control xacro, "
                    "joint limits, package.xml, CMakeLists.txt, launch file, optional SRDF). "
                    "Leaving out --name or --dof starts interactive mode. Exit code 3 means "
                    "some files differed and were kept.")
    p.add_argument("--name", help="robot name (a ROS package name: [a-z][a-z0-9_]*)")
    p.add_argument("--dof", help="number of actuated joints: 6 or 7")
    p.add_argument("--with-moveit", action="store_true",
                   help="add srdf/<name>.srdf and config/kinematics.yaml")
    p.add_argument("--no-launch", action="store_true", help="do not write launch/")
    p.add_argument("--force", action="store_true",
                   help="overwrite generated files that differ (never deletes other files)")
    p.add_argument("--output", default=".", help="folder to create the package in (default: .)")
    p.add_argument("--diff", action="store_true",
                   help="show how existing files differ from the generated ones; write nothing")
    p.set_defaults(run=run)


# validation of the answers ----------------------------------------------------------------
def check_name(value: str, *, force: bool = False) -> str:
    name = value.strip()
    if name.endswith("_description"):
        name = name[: -len("_description")]
    problems = []
    if not NAME_RE.match(name):
        problems.append("it must start with a lowercase letter and use only a-z, 0-9 and _")
    if "__" in name:
        problems.append("it must not contain two underscores in a row")
    if name.endswith("_"):
        problems.append("it must not end with an underscore")
    if len(name) < 2:
        problems.append("it must be at least two characters long")
    if problems:
        raise UsageError(
            f"'{value}' is not a valid robot name",
            what="A ROS package name (REP 144): lowercase letters, digits and underscores, "
                 "starting with a letter; the package becomes <name>_description",
            why="; ".join(problems).capitalize(),
            how="Use a name such as my_robot or acme_arm6",
        )
    builtins = {spec.robot for spec in builtin_specs().values()} | {
        p.removesuffix("_description") for p in builtin_specs()}
    if name in builtins and not force:
        raise UsageError(
            f"'{name}' is the name of a built-in robot",
            what="A name that does not shadow a built-in package",
            why=f"{name}_description ships with PLEM Runtime; a package of the same name on "
                "PLEM_PACKAGE_PATH would replace it for every launch",
            how="Choose another name, or pass --force if you mean to shadow it",
        )
    return name


def check_dof(value: str) -> int:
    try:
        dof = int(str(value).strip())
    except ValueError:
        dof = None
    if dof not in SUPPORTED_DOFS:
        supported = " or ".join(map(str, SUPPORTED_DOFS))
        raise UsageError(
            f"--dof {value} is not supported",
            what=f"A DOF the RT driver is built for: {supported}",
            why=f"Got '{value}'. The RT driver's shared-memory layout is fixed per DOF at "
                "build time (spec: IPC Compatibility)",
            how=f"Use --dof {supported}. Robots with 8+ DOF require a custom build of the RT "
                "driver: add the DOF to SUPPORTED_DOFS in plem_runtime/supported_dofs.py",
        )
    return dof


def check_yes_no(value: str) -> bool:
    answer = value.strip().lower()
    if answer in ("y", "yes"):
        return True
    if answer in ("n", "no"):
        return False
    raise UsageError("Please answer y or n", what="y or n", why=f"Got '{value}'",
                     how="Type y or n")


# interactive mode ------------------------------------------------------------------------
class _NoAnswer(Exception):
    pass


class Prompter:
    """Asks questions on a terminal or reads answers piped on stdin; never waits forever on
    a silent pipe (ANSWER_TIMEOUT)."""

    def __init__(self, stdin, stdout) -> None:
        self.stdin, self.stdout = stdin, stdout
        try:
            self.fd = stdin.fileno() if stdin is not None and not stdin.closed else None
            if self.fd is not None:
                os.fstat(self.fd)
        except (OSError, ValueError):
            self.fd = None
        self.tty = self.fd is not None and os.isatty(self.fd)

    @property
    def available(self) -> bool:
        return self.fd is not None

    def _readline(self) -> str:
        if not self.tty:
            timeout = float(os.environ.get("PLEM_PROMPT_TIMEOUT", ANSWER_TIMEOUT))
            ready, _, _ = select.select([self.fd], [], [], timeout)
            if not ready:
                raise _NoAnswer(f"no answer on stdin within {timeout:g} s")
        line = self.stdin.readline()
        if not line:
            raise _NoAnswer("stdin ended before an answer")
        return line.rstrip("\r\n")

    def ask(self, question: str, default: str, check, *, required: bool = True):
        """Ask until ``check`` accepts the answer. When stdin ends, an optional question
        takes its default; a required one raises _NoAnswer."""
        for _ in range(MAX_ATTEMPTS):
            self.stdout.write(f"{question} [{default}]: ")
            self.stdout.flush()
            try:
                answer = self._readline().strip() or default
            except _NoAnswer:
                if required:
                    raise
                answer = default
            if not self.tty:
                self.stdout.write(answer + "\n")
            try:
                return check(answer)
            except UsageError as err:
                self.stdout.write(f"  {err.title}. {err.why}. {err.how}.\n")
        raise _NoAnswer(f"no valid answer after {MAX_ATTEMPTS} attempts")


def _missing_flags_error(missing: list[str], reason: str) -> UsageError:
    flags = " ".join(f"--{m} <{m}>" for m in missing)
    return UsageError(
        f"plem create-description needs {' and '.join('--' + m for m in missing)}",
        what="--name and --dof on the command line, or answers in interactive mode "
             "(a terminal, or answers piped on stdin)",
        why=f"Missing {' and '.join('--' + m for m in missing)}; {reason}",
        how=f"Run: plem create-description {flags} [--with-moveit]",
    )


def interactive(args, stdin=None, stdout=None) -> None:
    """Fill args.name / args.dof / args.with_moveit by asking."""
    prompter = Prompter(sys.stdin if stdin is None else stdin,
                        sys.stdout if stdout is None else stdout)
    missing = [m for m in ("name", "dof") if getattr(args, m) is None]
    if not prompter.available:
        raise _missing_flags_error(missing, "there is no terminal and no stdin to ask on")
    try:
        if args.name is None:
            args.name = prompter.ask("Robot name", "my_robot",
                                     lambda v: check_name(v, force=args.force))
        if args.dof is None:
            args.dof = prompter.ask("Number of joints (6 or 7)", "6", check_dof)
        if not args.with_moveit:
            args.with_moveit = prompter.ask("Add MoveIt (an SRDF for the planner)? (y/n)", "n",
                                            check_yes_no, required=False)
    except _NoAnswer as exc:
        raise _missing_flags_error(missing, f"interactive mode stopped: {exc}") from None


# writing ----------------------------------------------------------------------------------
def classify(root: Path, files: dict[str, str]) -> dict[str, str]:
    """rel -> 'create' | 'unchanged' | 'differs'."""
    out = {}
    for rel, text in files.items():
        path = root / rel
        try:
            current = path.read_text()
        except FileNotFoundError:
            out[rel] = "create"
            continue
        except (OSError, UnicodeDecodeError):
            out[rel] = "differs"
            continue
        out[rel] = "unchanged" if current == text else "differs"
    return out


def _check_output(output: Path) -> None:
    try:
        output.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=output, prefix=".plem-write-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(
            f"Cannot write to the output folder '{output}'",
            what="An output folder that exists (or can be created) and is writable",
            why=f"{type(exc).__name__}: {exc.strerror or exc}",
            how="Choose another folder with --output, or fix its permissions",
        ) from None


def run(args) -> int:
    if args.name is None or args.dof is None:
        interactive(args)
    name = check_name(str(args.name), force=args.force)
    dof = check_dof(str(args.dof))
    output = Path(args.output).expanduser()
    package = f"{name}_description"
    launch_file = None if args.no_launch else \
        render_template("bringup.launch.py.in", package=package)
    spec = generic_arm(name, dof, with_srdf=bool(args.with_moveit), launch_file=launch_file)
    files = render(spec)
    root = output / package
    status = classify(root, files)

    if args.diff:
        for rel, state in status.items():
            if state == "differs":
                current = (root / rel).read_text(errors="replace").splitlines(keepends=True)
                sys.stdout.writelines(difflib.unified_diff(
                    current, files[rel].splitlines(keepends=True),
                    fromfile=f"{package}/{rel} (yours)", tofile=f"{package}/{rel} (generated)"))
        return int(ExitCode.OK)

    _check_output(output)
    for folder in {(root / rel).parent for rel in files}:
        remove_stale_temporaries(folder)
    counts = {"created": 0, "unchanged": 0, "skipped": 0, "overwritten": 0}
    extras = []
    if args.with_moveit:
        extras.append("with MoveIt")
    if not args.no_launch:
        extras.append("with launch file")
    print(f"{package} in {output} ({dof} DOF{', ' if extras else ''}{', '.join(extras)})")
    for rel, state in status.items():
        if state == "unchanged":
            result = "unchanged"
        elif state == "differs" and not args.force:
            result = "skipped"
        else:
            try:
                write_atomic(root / rel, files[rel])
            except OSError as exc:
                raise PlemError(
                    f"Could not write {package}/{rel}",
                    what="Every generated file written completely (atomically)",
                    why=f"{type(exc).__name__}: {exc.strerror or exc}; the file was left as "
                        "it was",
                    how="Free disk space or fix permissions, then run the same command "
                        "again: files already written are reported as unchanged",
                ) from None
            result = "overwritten" if state == "differs" else "created"
        counts[result] += 1
        note = ""
        if result == "skipped":
            note = "  (differs from the generated file; kept)"
        print(f"  {result:<12}{rel}{note}")
    print("Summary: " + ", ".join(f"{n} {k}" for k, n in counts.items()))
    if counts["skipped"]:
        cmd = f"plem create-description --name {name} --dof {dof}" + \
              (" --with-moveit" if args.with_moveit else "") + \
              (" --no-launch" if args.no_launch else "") + \
              (f" --output {args.output}" if args.output != "." else "")
        print(f"See the differences with: {cmd} --diff   (overwrite with --force)")
    from plem_runtime.cli.validate_description import render_human
    from plem_runtime.description.loader import validate

    report = validate(str(root))
    text = render_human(report)
    if report.findings:
        print(text)
    print("Validation: " + text.splitlines()[-1])
    print(f"Next: PLEM_PACKAGE_PATH={output} plem-launch description_package:={package}")
    return EXIT_SKIPPED if counts["skipped"] else int(ExitCode.OK)
