"""Where the runtime's data folders are: ``configs/`` (the built-in description packages)
and ``bringup/`` (the bringups as launch files, and the templates).

Both are top-level packages beside ``plem_runtime`` in a checkout and in site-packages alike
(the source tree is the import tree), found as the imported package's folder; this is the
one function that finds them. Each one's ``__init__`` names itself in ``PLEM_RESOURCES``, so a
foreign package of the same name that shadows ours is reported, not read.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Literal

from plem_runtime.errors import PlemError

Folder = Literal["configs", "bringup"]


def resource_dir(name: Folder) -> Path:
    """The installed (or checked-out) folder of ``configs`` or ``bringup``."""
    try:
        module = importlib.import_module(name)
    except ImportError as exc:
        raise _missing(name, f"it cannot be imported: {exc}") from None
    if getattr(module, "PLEM_RESOURCES", None) != name:
        where = getattr(module, "__file__", None) or list(getattr(module, "__path__", []))
        raise _missing(name, f"the '{name}' that Python finds is another package's ({where})")
    # a regular package's one folder (what importlib.resources.files gives for it, without
    # importing importlib.resources: 9 ms of every validation)
    return Path(next(iter(module.__path__)))


def _missing(name: str, why: str) -> PlemError:
    return PlemError(f"The runtime's '{name}' folder is missing",
                     what=f"The '{name}' package installed with plem-runtime",
                     why=why,
                     how="Reinstall plem-runtime (pip install --force-reinstall plem-runtime), "
                         "in a virtual environment of its own if another package uses the "
                         "same name")
