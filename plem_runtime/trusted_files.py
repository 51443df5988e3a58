"""Reading files a component may trust: regular files of a bounded size, and files that only
this user can have written.

:func:`read_regular` reads a file named by a description (a mesh): it must be a regular file
(never a device such as ``/dev/zero``, a FIFO or a socket: each is refused before a byte is
read, and a FIFO is opened non-blocking, so it cannot hang the reader), of at most
``max_bytes``. Symbolic links are followed, as ROS follows them in a package.

:func:`read_private` reads a file this process wrote earlier to reuse it (a cache): the file
must be this user's own, regular, not writable by group or others, reached without following
a symbolic link, and in a folder that :func:`untrusted_folder` finds private. Anything else
may have been planted by another local user (``/tmp`` is shared) and is refused with the
reason.

A folder is private when it is this user's, not writable by group or others, and every folder
above it is this user's or root's and not writable by others unless sticky (``/tmp``: others
may create there, never rename or remove what is ours). Its path is resolved first, and the
resolved path is what is opened: every folder on it is one only this user or root can change,
so no one else can swap a link or a folder into it afterwards.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from plem_runtime.errors import FileNotRead


class UntrustedFile(FileNotRead, OSError):
    """A file refused by :func:`read_regular` or :func:`read_private`; ``str()`` says why."""


def _mode(st: os.stat_result) -> str:
    return f"{stat.S_IMODE(st.st_mode):o}"


def _kind(st: os.stat_result) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link")):
        if test(st.st_mode):
            return name
    return "not a regular file"


def file_problem(st: os.stat_result, max_bytes: int) -> str | None:
    """Why a file of this ``stat`` may not be read (not regular, or too large), or None."""
    if not stat.S_ISREG(st.st_mode):
        return f"it is {_kind(st)}, not a regular file"
    if st.st_size > max_bytes:
        return f"it is {st.st_size / 2 ** 20:.1f} MiB, more than the " \
               f"{max_bytes / 2 ** 20:g} MiB allowed"
    return None


def _read_fd(fd: int, max_bytes: int) -> bytes:
    """At most ``max_bytes`` from ``fd``; UntrustedFile when there is more (it grew)."""
    chunks, total = [], 0
    while True:
        chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)
        total += len(chunk)
        if total > max_bytes:
            raise UntrustedFile(f"it grew past the {max_bytes / 2 ** 20:g} MiB allowed "
                                "while it was read")


def _open(path: Path, flags: int) -> int:
    try:
        return os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP and flags & os.O_NOFOLLOW:
            raise UntrustedFile("it is a symbolic link (never followed here)") from None
        raise


def read_regular(path: Path, max_bytes: int) -> bytes:
    """The bytes of regular file ``path`` (links followed), at most ``max_bytes``. Raises
    UntrustedFile (not regular, too large) or another OSError (not found, no permission)."""
    fd = _open(path, 0)
    try:
        problem = file_problem(os.fstat(fd), max_bytes)
        if problem:
            raise UntrustedFile(problem)
        return _read_fd(fd, max_bytes)
    finally:
        os.close(fd)


def untrusted_folder(folder: Path) -> str | None:
    """Why ``folder`` is not private to this user (see the module), or None when it is.
    A folder that does not exist is not private."""
    me = os.geteuid()
    try:
        resolved = folder.resolve(strict=True)
        st = resolved.stat()
    except (OSError, RuntimeError) as exc:
        return f"{folder} cannot be checked ({exc})"
    if not stat.S_ISDIR(st.st_mode):
        return f"{resolved} is not a folder"
    if st.st_uid != me:
        return f"{resolved} is owned by uid {st.st_uid}, not by this user (uid {me})"
    if st.st_mode & 0o022:
        return f"{resolved} is writable by group or others (mode {_mode(st)})"
    for above in resolved.parents:
        try:
            st = above.stat()
        except OSError as exc:
            return f"{above} cannot be checked ({exc})"
        if st.st_uid not in (0, me):
            return f"{above} is owned by uid {st.st_uid}, who could replace what is in it"
        if st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
            return f"{above} is writable by group or others (mode {_mode(st)}, not sticky), who " \
                   "could replace what is in it"
    return None


def read_private(path: Path, max_bytes: int) -> bytes:
    """The bytes of ``path``, once it is known that only this user can have written it (see
    the module). Raises UntrustedFile with the reason, or another OSError."""
    # resolved once: the folder opened is the folder checked (a second resolve followed a
    # link of another user's that had been swapped since the check)
    try:
        folder = path.parent.resolve(strict=True)
    except (OSError, RuntimeError) as exc:
        raise UntrustedFile(f"{path.parent} cannot be checked ({exc})") from None
    problem = untrusted_folder(folder)
    if problem:
        raise UntrustedFile(problem)
    fd = _open(folder / path.name, os.O_NOFOLLOW)
    try:
        st = os.fstat(fd)
        problem = file_problem(st, max_bytes)
        if problem is None and st.st_uid != os.geteuid():
            problem = f"it is owned by uid {st.st_uid}, not by this user (uid {os.geteuid()})"
        if problem is None and st.st_mode & 0o022:
            problem = f"it is writable by group or others (mode {_mode(st)})"
        if problem:
            raise UntrustedFile(problem)
        return _read_fd(fd, max_bytes)
    finally:
        os.close(fd)
