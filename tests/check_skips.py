"""Fail on a skip that tests/allowed_skips.txt does not name: ``python tests/check_skips.py
REPORT.xml`` (a pytest JUnit report). A skip is a hidden failure unless the machine truly lacks
what the test needs, and the allow-list says what that may be."""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ALLOWED = Path(__file__).with_name("allowed_skips.txt")


def allowed() -> list[tuple[str, str]]:
    rules = []
    for line in ALLOWED.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            prefix, reason, _why = (part.strip() for part in line.split("|"))
            rules.append((prefix.removesuffix(".py"), reason))
    return rules


def skips(report: Path) -> list[tuple[str, str]]:
    """(test id, reason) of every skipped test case in a JUnit report."""
    out = []
    for case in ET.parse(report).iter("testcase"):
        skipped = case.find("skipped")
        if skipped is None:
            continue
        # the classname is the dotted path of the module (tests.test_x), then any class:
        # compared as tests/test_x[/Class]::name with the allow-list's prefixes
        path = case.get("classname", "").replace(".", "/")
        out.append((f"{path}::{case.get('name')}" if path else case.get("name", ""),
                    skipped.get("message", "")))
    return out


def unexpected(report: Path) -> list[tuple[str, str]]:
    rules = allowed()
    return [(test, reason) for test, reason in skips(report)
            if not any(test.startswith(prefix) and text in reason for prefix, text in rules)]


def main(argv: list[str]) -> int:
    found = skips(Path(argv[0]))
    bad = unexpected(Path(argv[0]))
    for test, reason in found:
        print(f"{'NOT ALLOWED' if (test, reason) in bad else 'allowed'}: skip {test}: {reason}")
    if bad:
        print(f"CI: {len(bad)} skip(s) not on tests/allowed_skips.txt: a skip is a hidden "
              "failure unless the machine lacks what the test needs")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
