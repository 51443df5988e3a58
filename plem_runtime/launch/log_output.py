"""The supervisor's output, apart from supervision: its own lines and every component's,
``[component] line``, coloured on a terminal, plain with syslog priority prefixes under
systemd's journal, and copied plain to ``logs/<component>.log`` in the launch folder.

:class:`Output` writes one line (masking the launch's secrets); :class:`LogPump` is the thread
that copies one child's output through it, and never stops before the child's stream ends.
"""

from __future__ import annotations

import os
import re
import sys
import threading
import zlib
from pathlib import Path
from typing import Callable, TextIO

ANSI_RE = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
#: A component's colour on a terminal: picked from its name, so it never changes.
PALETTE = ("\x1b[36m", "\x1b[32m", "\x1b[35m", "\x1b[34m", "\x1b[33m", "\x1b[31m", "\x1b[96m")


def colour(component: str) -> str:
    if component == "plem_launch":
        return "\x1b[1m"
    return PALETTE[zlib.crc32(component.encode()) % len(PALETTE)]


class LogPump(threading.Thread):
    """Copies a child's output line by line: prefixed (coloured on a terminal) to the
    supervisor's output, and plain to logs/<component>.log in the launch folder."""

    def __init__(self, name: str, stream: TextIO, out, logfile: Path | None) -> None:
        super().__init__(name=f"log-{name}", daemon=True)
        self.component, self.stream, self.out, self.logfile = name, stream, out, logfile

    def run(self) -> None:
        """Never stops before the stream ends: a pump that died would leave the child's pipe
        to fill and its writes (the RT loop's too) to block. Bytes that are not UTF-8 (a
        vendor plugin echoing a serial port) are replaced, and a line that cannot be
        written is counted and skipped."""
        try:  # private (0600): a component may print what it should not
            f = open(os.open(self.logfile, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600), "a",
                     buffering=1, errors="replace") if self.logfile else None
        except OSError:
            f = None
        self.dropped = 0
        try:
            while True:
                try:
                    raw = self.stream.readline()
                except ValueError:
                    return  # the stream closed under us at shutdown
                except OSError:
                    return
                if not raw:
                    return
                line = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
                line = self.out.mask(line.rstrip("\n"))
                try:
                    if f is not None:
                        f.write(ANSI_RE.sub("", line) + "\n")
                    self.out(self.component, line)
                except Exception:  # noqa: BLE001 - the pump must outlive any one line
                    self.dropped += 1
        finally:
            if f is not None:
                f.close()


class Output:
    """The supervisor's own output: ``[component] line``, coloured on a terminal; under
    systemd (JOURNAL_STREAM or INVOCATION_ID) plain with syslog priority prefixes."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stdout
        self.journal = bool(os.environ.get("JOURNAL_STREAM") or os.environ.get("INVOCATION_ID"))
        self.colour = not self.journal and hasattr(self.stream, "isatty") and \
            self.stream.isatty() and not os.environ.get("NO_COLOR")
        self.lock = threading.Lock()
        #: Masks the launch's secret values in every line (plem_runtime.secrets.Masker).
        self.mask: Callable[[str], str] = lambda line: line

    @staticmethod
    def priority(line: str) -> int:
        head = line.lstrip()[:16].upper()
        if head.startswith(("ERROR", "CRITICAL", "FATAL", "TRACEBACK")):
            return 3
        if head.startswith("WARNING"):
            return 4
        if head.startswith("DEBUG"):
            return 7
        return 6

    def __call__(self, component: str, line: str) -> None:
        line = self.mask(line)
        if self.journal:
            text = f"<{self.priority(line)}>[{component}] {ANSI_RE.sub('', line)}"
        elif self.colour:
            text = f"{colour(component)}[{component}]\x1b[0m {line}"
        else:
            text = f"[{component}] {ANSI_RE.sub('', line)}"
        with self.lock:
            try:
                self.stream.write(text + "\n")
                self.stream.flush()
            except (BrokenPipeError, ValueError):
                pass
