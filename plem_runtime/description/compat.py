"""PLEM_COMPAT_VERSION: the protocol version a package was written for, and the rule for
whether this runtime accepts it.

The file holds one SemVer 2.0.0 version (``1.0.0``). The rule, as SemVer intends it for a
protocol: a package is compatible when its MAJOR equals the runtime's protocol MAJOR and its
MINOR is not newer than the runtime's (a 1.0 runtime accepts 1.0.x, refuses 1.1.0 and 2.0.0).
PATCH, pre-release and build metadata do not matter: a patch never changes the protocol.
"""

from __future__ import annotations

import re

from plem_runtime import PROTOCOL_VERSION

#: The most bytes a PLEM_COMPAT_VERSION file may hold: one version line, with room for a long
#: pre-release and build metadata. A larger file (or /dev/zero behind a link) is refused unread.
MAX_COMPAT_BYTES = 256

# The regular expression published with SemVer 2.0.0.
SEMVER_RE = re.compile(
    r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)"
    r"(?:-((?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*)(?:\.(?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*))*))?"
    r"(?:\+([0-9a-zA-Z-]+(?:\.[0-9a-zA-Z-]+)*))?$"
)


def parse_semver(text: str) -> tuple[int, int, int]:
    """(major, minor, patch) of a SemVer string; raises ValueError when it is not one."""
    m = SEMVER_RE.match(text)
    if not m:
        raise ValueError(f"{text!r} is not a SemVer version (MAJOR.MINOR.PATCH)")
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


def is_compatible(package_version: str, protocol: str = PROTOCOL_VERSION) -> bool:
    major, minor, _ = parse_semver(package_version)
    our_major, our_minor, _ = parse_semver(protocol)
    return major == our_major and minor <= our_minor
