"""Atomic file writes: a reader, a crash or a full disk sees the old file or the new one,
never a half-written file.

The text goes to a temporary file in the same folder (``.<name>.plem-tmp-<pid>``), is
flushed and fsynced, then renamed over the target with ``os.replace`` (atomic on POSIX), and
the folder is fsynced. On any error the temporary file is removed and the target is left as
it was. A process killed mid-write can leave its temporary file behind;
:func:`remove_stale_temporaries` removes those whose writer is gone.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

_TMP_RE = re.compile(r"^\..+\.plem-tmp-(\d+)$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Remove temporary files of dead writers in ``folder``; returns what was removed."""
    removed = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = _TMP_RE.match(entry.name)
        if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
            try:
                entry.unlink()
                removed.append(entry)
            except OSError:
                pass
    return removed


def write_atomic(path: Path, text: str, mode: int = 0o644) -> None:
    """Replace ``path`` with ``text`` atomically. Raises OSError; the target is untouched
    on failure."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.plem-tmp-{os.getpid()}")
    data = text.encode("utf-8")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
        try:
            view = memoryview(data)
            while view:
                written = os.write(fd, view)
                view = view[written:]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
