"""Plugin lookup through entry-point groups (ROS2's pluginlib, without ROS).

============================  ===============================================================
group                         what registers there
============================  ===============================================================
``plem.hardware``             hardware interfaces named in the URDF's ``<plugin>`` tag
``plem.kinematics``           IK solvers named in kinematics.yaml ``kinematics_solver``
``plem.policies``             AI server policies
``plem.backends``             RT driver robot backends (simulated arm, EtherCAT, vendor SDKs)
============================  ===============================================================

A plugin is registered by the package that provides it, in its ``pyproject.toml``::

    [project.entry-points."plem.hardware"]
    "my_package/MyHardwareInterface" = "my_package.hardware:MyHardwareInterface"

The runtime's own plugins are registered the same way, so "installed" lists them too.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import TYPE_CHECKING

from plem_runtime.errors import ComponentError

if TYPE_CHECKING:
    import importlib.metadata

HARDWARE_GROUP = "plem.hardware"
KINEMATICS_GROUP = "plem.kinematics"
POLICIES_GROUP = "plem.policies"
BACKENDS_GROUP = "plem.backends"

#: The hardware plugin that talks to the RT driver through shared memory: with it the RT
#: driver owns the measured joint state; with any other (mock or a vendor's), the controller
#: manager does.
BUILTIN_HARDWARE = "hardware/HardwareInterface"

#: Legacy plugin names real vendor packages still use -> the name they stand for.
DEPRECATED_ALIASES = {"fake_components/GenericSystem": "mock_components/GenericSystem"}


#: Every installed entry point, read once by :func:`scan` (a fork server's, before it forks:
#: its children look plugins up in it), and the import path's folders as they were then.
#: None: each lookup reads the installed packages.
_SCANNED: "importlib.metadata.EntryPoints | None" = None
_SCANNED_FOLDERS: tuple = ()


def _folders() -> tuple:
    """Each folder of the import path with its modification time: installing, removing or
    upgrading a package adds or removes its .dist-info folder there."""
    found = []
    for path in sys.path:
        with contextlib.suppress(OSError):
            found.append((path, os.stat(path or ".").st_mtime_ns))
    return tuple(found)


def scan() -> None:
    """Read every installed package's entry points now, for this process and the processes
    forked from it; a lookup reads them again once a folder of the import path has changed
    (a package installed, removed or upgraded since)."""
    import importlib.metadata

    global _SCANNED, _SCANNED_FOLDERS
    _SCANNED_FOLDERS = _folders()
    _SCANNED = importlib.metadata.entry_points()


def installed(group: str) -> dict[str, importlib.metadata.EntryPoint]:
    """Every entry point registered in ``group``, by name."""
    if _SCANNED is not None and _folders() != _SCANNED_FOLDERS:
        scan()  # (changed since: read again)
    if _SCANNED is not None:
        return {ep.name: ep for ep in _SCANNED.select(group=group)}
    import importlib.metadata  # 15-30 ms: only when a plugin is looked up

    return {ep.name: ep for ep in importlib.metadata.entry_points(group=group)}


def load(group: str, name: str, kind: str):
    """Load the object registered as ``name`` in ``group``; a WHAT/WHY/HOW error names the
    plugin and the installed ones when it is missing or fails to import."""
    eps = installed(group)
    available = ", ".join(sorted(eps)) or "none"
    if name not in eps:
        raise ComponentError(
            f"{kind} plugin '{name}' is not installed",
            what=f"A {kind} registered under the entry-point group '{group}'",
            why=f"Installed {kind} plugins: {available}",
            how=f"Install the package that provides '{name}', or register it in its "
                f"pyproject.toml under [project.entry-points.\"{group}\"]",
        )
    try:
        return eps[name].load()
    except Exception as exc:  # a plugin's import error is the plugin author's to fix
        raise ComponentError(
            f"{kind} plugin '{name}' failed to load",
            what=f"'{eps[name].value}' imports and defines the {kind}",
            why=f"{type(exc).__name__}: {exc}",
            how=f"Fix or reinstall the package providing '{name}'. Installed: {available}",
        ) from None
