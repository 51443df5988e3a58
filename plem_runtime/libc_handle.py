"""The C library through ctypes, loaded once per process (prctl, mlockall, sched calls).

``ctypes.util.find_library("c")`` runs ``ldconfig -p`` (or gcc) in a subprocess: 7 ms here,
which every component paid at its start (the parent-death watch) and every child of the fork
server again (its process name), with a process spawned each time on a 2-core machine. glibc's
soname is opened first; find_library only where it is not there (musl, another libc).
"""

from __future__ import annotations

import ctypes
import functools


@functools.lru_cache(maxsize=None)
def libc() -> ctypes.CDLL:
    try:
        return ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        from ctypes.util import find_library

        return ctypes.CDLL(find_library("c") or "libc.so.6", use_errno=True)
