"""ROS-style ``name:=value`` arguments, as ``ros2 launch`` takes them.

    >>> parse_ros_args(["rate:=500"], {"rate": "RT loop rate (Hz)"})
    {'rate': '500'}

An unknown name is a UsageError that lists the valid names and suggests the nearest one.
"""

from __future__ import annotations

import difflib
from typing import Iterable, Mapping

from plem_runtime.errors import UsageError


def is_ros_arg(token: str) -> bool:
    return ":=" in token and not token.startswith("-")


def parse_ros_args(tokens: Iterable[str], allowed: Mapping[str, str], *, prog: str = "plem"
                   ) -> dict[str, str]:
    """``name:=value`` tokens -> {name: value}; ``allowed`` maps each valid name to its help."""
    out: dict[str, str] = {}
    for token in tokens:
        name, sep, value = token.partition(":=")
        if not sep or not name:
            raise UsageError(
                f"{prog}: cannot read argument '{token}'",
                what="Arguments of the form name:=value",
                why=f"'{token}' is not name:=value",
                how="Valid arguments: " + ", ".join(f"{n}:=" for n in allowed),
            )
        if name not in allowed:
            close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.5)
            raise UsageError(
                f"{prog}: unknown argument '{name}'",
                what="One of: " + ", ".join(f"{n}:=" for n in allowed),
                why=f"'{name}:=' is not a valid argument",
                how=(f"Did you mean '{close[0]}:='? " if close else "")
                    + f"Run `{prog} --help` for what each argument does",
            )
        out[name] = value
    return out
