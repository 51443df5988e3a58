"""Bringing a robot up: launch files (launch_file: ``Bringup``, ``Component``), the bringups
shipped in ``bringup/`` (bringups: the integrated launcher and its component registry, the
profiles, the templates), ``plem-launch`` arguments, resolution into a plan (resolve,
description_to_plan), the launch folder, the supervisor, its output (log_output) and its
restart policy, the fork servers the components start from (fork_server), sd_notify, systemd
units, and the process side of every node (node_runtime) with the scaffold of its work
(node_scope: its timers, and its declarations released in reverse order). The scaffold is
here, beside the node runtime, because it holds a node's Bus: it is process wiring, not a
part's logic.

May import: ai, bridge, motion, client, control, rt, bus, description and the core. Never
nodes: the supervisor starts them as processes, by module name (the fork server reads a
node's source for what to preload; it runs the node only in the forked component).

A launch file imports its names from here::

    from plem_runtime.launch import Bringup, profile
"""

from __future__ import annotations

import importlib.util
from typing import TYPE_CHECKING

__all__ = ["Bringup", "Component", "load_launch_file", "profile"]

if TYPE_CHECKING:
    from plem_runtime.launch.bringups import profile
    from plem_runtime.launch.launch_file import Bringup, Component, load_launch_file


def __getattr__(name: str):
    """The launch file names, imported at their first use (PEP 562): a process that imports
    only a module of this part (a fork server, a node's runtime) does not import them. They
    were 30 ms of plem-launch's start before the fork servers could start, and of each
    server's."""
    if name == "profile":
        from plem_runtime.launch.bringups import profile
        return profile
    if name in ("Bringup", "Component", "load_launch_file"):
        from plem_runtime.launch import launch_file
        return getattr(launch_file, name)
    if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}"):
        return importlib.import_module(f"{__name__}.{name}")  # a module of the part
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
