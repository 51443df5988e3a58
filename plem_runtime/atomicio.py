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


def _write_file(path: Path, text: str, mode: int) -> None:
    """Write and fsync ``path`` (a temporary name: the caller renames it into place)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        view = memoryview(text.encode("utf-8"))
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    """Make the renames in ``folder`` durable (best effort)."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def write_atomic(path: Path, text: str, mode: int = 0o644) -> None:
    """Replace ``path`` with ``text`` atomically. Raises OSError; the target is untouched
    on failure."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.plem-tmp-{os.getpid()}")
    try:
        _write_file(tmp, text, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def write_all(files: dict[str, tuple[str, int]], folder: Path) -> list[Path]:
    """Write every file (name -> (text, mode)) into ``folder``, or none of them. Each goes to
    a temporary name first (as :func:`write_atomic`); only then does each replace its target,
    the old file kept aside until all are in place. Any failure puts the old files back and
    removes the new ones, and raises the OSError: the folder is as it was."""
    folder.mkdir(parents=True, exist_ok=True)
    pid = os.getpid()
    staged: list[tuple[Path, Path]] = []
    done: list[tuple[Path, Path | None]] = []  # (target, its old file aside, or None)
    try:
        for name, (text, mode) in files.items():
            part = folder / f".{name}.plem-tmp-{pid}"
            staged.append((part, folder / name))
            _write_file(part, text, mode)
            os.chmod(part, mode)  # not narrowed by the umask
        for part, target in staged:
            old = None
            if target.exists() or target.is_symlink():
                old = folder / f".{target.name}.plem-old-{pid}"
                os.replace(target, old)
            done.append((target, old))
            os.replace(part, target)
    except BaseException:
        for target, old in reversed(done):
            try:
                if old is not None:
                    os.replace(old, target)
                elif target.exists():
                    target.unlink()
            except OSError:
                pass
        for part, _ in staged:
            try:
                part.unlink()
            except FileNotFoundError:
                pass
        raise
    for _, old in done:
        if old is not None:
            try:
                old.unlink()
            except FileNotFoundError:
                pass
    _fsync_dir(folder)
    return [target for _, target in staged]
