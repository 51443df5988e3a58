"""Names that become one chunk of a Zenoh key: the one rule, for every part that takes one.

A robot name is the ``{robot}`` of ``plem/{robot}/...`` (and of its shared-memory segment,
``/dev/shm/plem_<robot>``); a controller name is the ``{controller}`` of its goal keys; a
package name is where the default robot name comes from. Each must be a non-empty run of
``[A-Za-z0-9_]`` (ROS2 names allow no more: a node or topic token is letters, digits and
``_``), at most :data:`MAX_LENGTH` long:

- ``*`` and ``**`` are Zenoh wildcards: a robot named ``*`` subscribes to, and serves, the
  keys of every robot on the router, so a client of another robot moves it;
- ``/`` splits a key: ``a/b`` puts this robot's keys under robot ``a``;
- ``$`` is Zenoh's reserved character (``$*``), and ``?`` and ``#`` are refused in keys;
- any other character would be folded into ``_`` by a file name or refused by a key, so two
  robots (``a-b``, ``a.b``, ``a_b``) would share a segment.

:func:`problem` says what is wrong with a name (None when nothing is); :func:`check` raises a
:class:`~plem_runtime.errors.PlemError` with WHAT/WHY/HOW. The launch arguments, the
validator, the bus, the client, the shared-memory segment and the standalone node runs all
call these two, so no entry point has a rule of its own. Joint names are free: they travel
in payloads, never in keys.
"""

from __future__ import annotations

import re

from plem_runtime.errors import PlemError, UsageError

#: The characters a key chunk may hold.
ALLOWED = "letters A-Z and a-z, digits 0-9 and '_'"
#: The longest name: a segment's file name (plem_<robot> and its .tmp-<pid>) stays far below
#: NAME_MAX (255), and a key below what a router log shows on one line.
MAX_LENGTH = 100
_CHUNK = re.compile(r"[A-Za-z0-9_]+")
_BAD = re.compile(r"[^A-Za-z0-9_]")

_WHY = {
    "*": "'*' is a Zenoh wildcard: plem/*/... matches the keys of every robot on the router, "
         "so this one would take other robots' commands",
    "/": "'/' splits a key into chunks: this robot's keys would be those of another robot "
         "(plem/a/b/... is robot 'a')",
    "$": "'$' is Zenoh's reserved character ($* is a wildcard inside a chunk): its keys are "
         "refused",
    "?": "'?' starts a query's parameters: Zenoh refuses it in a key",
    "#": "'#' is refused by Zenoh in a key",
}


def _shown(char: str) -> str:
    return repr(char) if char.isprintable() and char != " " else f"U+{ord(char):04X}"


def problem(name: object) -> str | None:
    """Why ``name`` cannot be one key chunk (a sentence for a WHY: which character, where,
    and what it would do), or None when it can."""
    if not isinstance(name, str):
        return f"It is {type(name).__name__}, not text"
    if not name:
        return "It is empty: plem//... names no robot"
    if len(name) > MAX_LENGTH:
        return f"It is {len(name)} characters long, more than {MAX_LENGTH}"
    if _CHUNK.fullmatch(name):
        return None
    bad = _BAD.search(name)
    char = bad.group() if bad else name[0]
    at = f"{_shown(char)} (at position {bad.start() + 1 if bad else 1})"
    why = _WHY.get(char, f"{_shown(char)} is not one of the {ALLOWED}: two robots' "
                         "segment names would collide (a-b and a.b fold into a_b) or their keys "
                         "be refused")
    return f"It has {at}: {why}"


def suggest(name: object) -> str | None:
    """A valid name close to ``name`` (each bad character as ``_``), for a message; None
    when nothing is left of it."""
    if not isinstance(name, str):
        return None
    fixed = _BAD.sub("_", name)[:MAX_LENGTH].strip("_")
    return fixed or None


def check(name: object, kind: str, *, how: str, arg: str | None = None,
          error: type[PlemError] = UsageError, file: str | None = None) -> str:
    """``name`` when it is a valid key chunk; else raise ``error`` naming the character and
    why. ``kind`` is what the name is (``robot name``, ``controller name``); ``arg`` the
    argument it was given as (``robot_name:=``, ``--robot ``), for the title."""
    why = problem(name)
    if why is None:
        return name  # type: ignore[return-value]
    plain = isinstance(name, str) and name and name.isprintable() and " " not in name
    shown = f"{name:.120}" if plain else f"{name!r:.120}"
    title = f"{arg}{shown} is not a valid {kind}" if arg else \
        f"{kind[:1].upper()}{kind[1:]} {name!r:.120} is not a valid name"
    raise error(title,
                what=f"A {kind} of {ALLOWED} only (one chunk of a Zenoh key), at most "
                     f"{MAX_LENGTH} characters",
                why=why, how=how, file=file)
