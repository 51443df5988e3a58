"""Reading a file that a package names, bounded: regular files only, and never past a cap.

Every name in a description package is an attacker's: it may point at a FIFO (an open for
reading blocks until a writer comes), at /dev/zero (endless), at a directory, or at a file far
larger than any description. :func:`read_regular` looks at what the name is before opening it
(so no device is ever opened), opens it without blocking, checks again what it opened (the name
may have been swapped in between), and reads at most ``limit`` bytes.

Example::

    >>> data = read_regular(Path("package.xml"), 1024 * 1024)  # doctest: +SKIP
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from plem_runtime.errors import FileNotRead

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


class FileRefused(FileNotRead):
    """A file that is not a regular file, or is larger than the cap. Deliberately not an
    OSError: a caller that skips missing files (xacro's optional includes) must not skip this.
    ``why`` says what was found, ``limit`` is the cap in bytes when the file was too large."""

    def __init__(self, path: Path, why: str, *, limit: int | None = None) -> None:
        super().__init__(f"{path}: {why}")
        self.path = Path(path)
        self.why = why
        self.limit = limit
        #: What the file was read as, for a message ("xacro file", "YAML file"); set by callers.
        self.what = "file"


def kind_of(mode: int) -> str:
    """What a file of ``mode`` is, for a message: "a FIFO (named pipe)", "a directory", ..."""
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def size_text(limit: int) -> str:
    """A byte count for a message: "8 MiB", "256 bytes"."""
    if limit >= 1024 * 1024 and limit % (1024 * 1024) == 0:
        return f"{limit // (1024 * 1024)} MiB"
    if limit >= 1024 and limit % 1024 == 0:
        return f"{limit // 1024} KiB"
    return f"{limit} bytes"


def _refuse_unless_regular(path: Path, st: os.stat_result, limit: int) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise FileRefused(path, f"it is {kind_of(st.st_mode)}, not a regular file")
    if st.st_size > limit:
        raise FileRefused(path, f"it is {st.st_size} bytes, over the cap of {size_text(limit)}",
                          limit=limit)


def read_regular(path: Path, limit: int) -> bytes:
    """The bytes of ``path`` (symlinks followed), at most ``limit`` of them.

    Raises :class:`FileRefused` when ``path`` is not a regular file or holds more than
    ``limit`` bytes, and OSError (FileNotFoundError, PermissionError, ...) when it cannot be
    opened. Never blocks on a FIFO and never opens a device."""
    path = Path(path)
    _refuse_unless_regular(path, os.stat(path), limit)
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    try:
        _refuse_unless_regular(path, os.fstat(fd), limit)  # swapped since the stat above?
        chunks, total = [], 0
        while total <= limit:
            chunk = os.read(fd, min(1024 * 1024, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    finally:
        os.close(fd)
    if total > limit:  # it grew while it was read
        raise FileRefused(path, f"it holds more than the cap of {size_text(limit)}", limit=limit)
    return b"".join(chunks)
