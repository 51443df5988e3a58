"""The ``plem`` command: subcommands for working with description packages and robots.

    plem --version
    plem validate-description wim_description
    plem validate-description ./my_robot_description --json
    plem create-description --name my_robot --dof 6 --with-moveit

Entry points are thin: they parse arguments and call the library. Every error a user can
cause is printed as WHAT/WHY/HOW with a non-zero exit code; set ``PLEM_DEBUG=1`` to see the
traceback of an unexpected internal error.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback

from plem_runtime import PROTOCOL_VERSION, __version__
from plem_runtime.errors import ExitCode, PlemError, UsageError, format_block


class ArgumentParser(argparse.ArgumentParser):
    """argparse that raises UsageError (WHAT/WHY/HOW, exit 2) instead of printing usage."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise UsageError(
            f"{self.prog}: {message}",
            what=f"A command line of the form: {self.format_usage().strip().removeprefix('usage: ')}",
            why=message[:1].upper() + message[1:],
            how=f"Run `{self.prog} --help` for the options",
        )


def version_string() -> str:
    return f"plem-runtime {__version__} (Description Package Protocol {PROTOCOL_VERSION})"


#: Each subcommand and the module that adds it: a command imports only its own module (plem
#: validate-description never imports Zenoh); --help and a mistyped command import them all.
COMMANDS = {
    "validate-description": "validate_description", "create-description": "create_description",
    "list": "operator_tools", "echo": "operator_tools", "hz": "operator_tools",
    "monitor": "operator_tools", "restart": "operator_tools",
    "record": "record_play", "reindex": "record_play", "plot": "record_play",
    "play": "record_play", "eval": "eval_command", "security": "security_command",
    "systemd": "systemd_command",
}
MODULES = ("validate_description", "create_description", "operator_tools", "record_play",
           "eval_command", "security_command", "systemd_command")


def build_parser(argv: list[str] | None = None) -> ArgumentParser:
    """The parser; with ``argv`` naming a known command, only that command's module."""
    import importlib

    parser = ArgumentParser(prog="plem", description="PLEM Runtime tools.")
    parser.add_argument("--version", action="version", version=version_string())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=ArgumentParser)
    first = next((a for a in argv or () if not a.startswith("-")), None)
    modules = [COMMANDS[first]] if first in COMMANDS else MODULES
    for name in modules:
        importlib.import_module(f"plem_runtime.cli.{name}").add_parser(sub)
    return parser


def run_main(func, argv) -> int:
    """Run ``func(argv) -> int`` with the runtime's error policy."""
    try:
        return int(func(argv))
    except PlemError as err:
        print(err.render(), file=sys.stderr)
        return int(err.exit_code)
    except KeyboardInterrupt:
        return int(ExitCode.INTERRUPTED)
    except BrokenPipeError:
        return int(ExitCode.OK)
    except Exception as exc:  # an internal error: say so plainly, keep the traceback optional
        if os.environ.get("PLEM_DEBUG"):
            traceback.print_exc()
        print(format_block(
            "ERROR", "Internal error in plem-runtime",
            what="The command to finish or to report a user error",
            why=f"{type(exc).__name__}: {exc}",
            how="Run again with PLEM_DEBUG=1 for the traceback and report it as a bug"),
            file=sys.stderr)
        return int(ExitCode.FAILURE)


def _main(argv) -> int:
    parser = build_parser(argv)
    args, extra = parser.parse_known_args(argv)
    if args.command is None:
        parser.print_help()
        return int(ExitCode.USAGE)
    args.extra = extra
    if extra and not getattr(args, "accepts_ros_args", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args.run(args)


def main(argv: list[str] | None = None) -> int:
    return run_main(_main, sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
