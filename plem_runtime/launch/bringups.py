"""The bringups shipped in ``bringup/``, found through plem_runtime.resources:

- the integrated launcher ``bringup/plem_launch.py``: what ``plem-launch`` runs with no
  launch file, and its component list, the registry (:func:`registry`);
- the deployment profiles ``bringup/profiles/<name>.launch.py`` (:func:`profile`,
  ``plem-launch <name>``);
- the templates ``bringup/templates/`` (:func:`render_template`).
"""

from __future__ import annotations

import functools
import string
from pathlib import Path

from plem_runtime.errors import UsageError
from plem_runtime.launch.launch_file import Bringup, Component, load_launch_file
from plem_runtime.resources import resource_dir

INTEGRATED = "plem_launch.py"
PROFILE_SUFFIX = ".launch.py"


def bringup_file(relative: str) -> Path:
    return resource_dir("bringup") / relative


@functools.lru_cache(maxsize=1)
def integrated() -> Bringup:
    """The integrated launcher (loaded once per process)."""
    return load_launch_file(bringup_file(INTEGRATED))


def registry() -> tuple[Component, ...]:
    """Every component type, in start order: the integrated launcher's components."""
    components = integrated().components
    if not components:
        raise UsageError("The integrated launcher lists no components",
                         what=f"bringup/{INTEGRATED} with Bringup(components=(...))",
                         why="Its Bringup has no components",
                         how="Reinstall plem-runtime")
    return components


def profiles() -> dict[str, Path]:
    folder = bringup_file("profiles")
    return {p.name[: -len(PROFILE_SUFFIX)]: p
            for p in sorted(folder.glob(f"*{PROFILE_SUFFIX}"))}


def profile(name: str) -> Bringup:
    """A shipped deployment profile by name (``robot_pc``, ``policy_host``, ...)."""
    known = profiles()
    if name not in known:
        raise UsageError(f"No bringup profile named '{name}'",
                         what=f"One of: {', '.join(known)}",
                         why=f"bringup/profiles/ has no {name}{PROFILE_SUFFIX}",
                         how="Name one of those, or give a package and its launch file: "
                             "plem-launch my_robot_description bringup.launch.py")
    return load_launch_file(known[name])


def render_template(name: str, **values: str) -> str:
    """``bringup/templates/<name>`` with ``$key`` replaced by ``values`` (string.Template)."""
    text = bringup_file(f"templates/{name}").read_text()
    return string.Template(text).substitute(values)
