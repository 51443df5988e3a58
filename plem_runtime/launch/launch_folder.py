"""The launch folder: ``/tmp/wim_launch_<timestamp>/``, one per launch, never shared.

It holds the expanded URDF (and SRDF), every auto-generated config under its spec name (so it
can be copied into the package's ``config/`` as it is), the resolved ``plan.json``, and
``logs/<component>.log``. ``PLEM_LAUNCH_ROOT`` moves the root (default ``/tmp``). The name is
``wim_launch_<YYYYmmdd_HHMMSS>`` with ``_2``, ``_3``, ... when two launches start in the same
second (the folder is created atomically, so they never share one).

Old folders do not pile up: after creating one, the oldest ``wim_launch_*`` folders beyond the
newest ``PLEM_LAUNCH_KEEP`` (default 10) are removed, except those of a launch still running
(their ``supervisor.pid`` names a live process).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

PREFIX = "wim_launch_"
DEFAULT_KEEP = 10


def root() -> Path:
    return Path(os.environ.get("PLEM_LAUNCH_ROOT", "/tmp"))


def create(now: float | None = None) -> Path:
    base = root()
    base.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d_%H%M%S", time.localtime(now))
    for n in range(1, 1000):
        path = base / (f"{PREFIX}{stamp}" + (f"_{n}" if n > 1 else ""))
        try:
            path.mkdir()
        except FileExistsError:
            continue
        (path / "logs").mkdir()
        (path / "supervisor.pid").write_text(f"{os.getpid()}\n")
        prune(keep=int(os.environ.get("PLEM_LAUNCH_KEEP", DEFAULT_KEEP)), current=path)
        return path
    raise OSError(f"could not create a launch folder under {base}")


def _in_use(path: Path) -> bool:
    try:
        pid = int((path / "supervisor.pid").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def prune(keep: int, current: Path | None = None) -> list[Path]:
    """Remove the oldest launch folders beyond ``keep`` (never a running launch's)."""
    base = root()
    try:
        folders = sorted((p for p in base.iterdir() if p.name.startswith(PREFIX) and p.is_dir()),
                         key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return []
    removed = []
    for path in folders[keep:]:
        if path == current or _in_use(path):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed
