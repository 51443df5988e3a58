"""The finding codes table (plem_runtime/description/findings.py) against the codes the
validator's source can emit, read statically so that a code used in one rare branch counts."""

import ast
import re
from pathlib import Path

import plem_runtime.description as description
from plem_runtime.description.findings import CODES, finding

CODE = re.compile(r"PLEM\d{3}")
#: The checks, and the command that adds simulator:=mujoco's (PLEM701, PLEM702)
SOURCES = sorted(Path(description.__file__).parent.glob("*.py")) + [
    Path(description.__file__).parent.parent / "cli" / "validate_description.py"]


def _code(node) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str) and \
            CODE.fullmatch(node.value):
        return node.value
    return None


def emitted_codes(tree: ast.AST) -> tuple[set[str], list[str]]:
    """(codes emitted, codes written anywhere else). A code is emitted where it is a call's
    first argument (``finding("PLEM101", ...)``, ``add("PLEM205", ...)``), a ``code=``
    keyword, or the fallback of an ``or`` (``exc.code or "PLEM201"``); a comparison only
    reads one. Any other place is reported, so that a new way of emitting is not missed."""
    emitted: set[str] = set()
    placed: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            if node.args and (c := _code(node.args[0])):
                emitted.add(c)
                placed.add(id(node.args[0]))
            for kw in node.keywords:
                if kw.arg == "code" and (c := _code(kw.value)):
                    emitted.add(c)
                    placed.add(id(kw.value))
        elif isinstance(node, ast.BoolOp) and isinstance(node.op, ast.Or) and \
                (c := _code(node.values[-1])):
            emitted.add(c)
            placed.add(id(node.values[-1]))
        elif isinstance(node, ast.Compare):
            placed.update(id(n) for n in [node.left, *node.comparators] if _code(n))
    elsewhere = [f"{c} at line {n.lineno}" for n in ast.walk(tree)
                 if (c := _code(n)) and id(n) not in placed]
    return emitted, elsewhere


def source_codes() -> dict[str, set[str]]:
    codes: dict[str, set[str]] = {}
    for path in SOURCES:
        emitted, elsewhere = emitted_codes(ast.parse(path.read_text()))
        assert not elsewhere, f"{path.name}: a code written where it is neither emitted " \
                              f"nor compared (teach this test the new way): {elsewhere}"
        for c in emitted:
            codes.setdefault(c, set()).add(path.name)
    return codes


def test_every_code_the_validator_emits_is_in_the_table_and_every_row_is_emitted():
    codes = source_codes()
    assert len(codes) > 50  # the scan reads the checks, not one module
    assert sorted(set(codes) - set(CODES)) == [], "emitted, but not in findings.py's table"
    assert sorted(set(CODES) - set(codes)) == [], "in findings.py's table, but never emitted"


def test_the_scan_sees_each_way_of_emitting_a_code_and_refuses_others():
    emitted, elsewhere = emitted_codes(ast.parse(
        'finding("PLEM101", "t")\nadd("PLEM205")\nraise E(code="PLEM004")\n'
        'x = exc.code or "PLEM201"\nif f.code == "PLEM109": pass\n'
        'TABLE = {"PLEM301": "a dict of codes"}\n'))
    assert emitted == {"PLEM101", "PLEM205", "PLEM004", "PLEM201"}
    assert elsewhere == ["PLEM301 at line 6"]


def test_the_no_position_range_code_is_documented_apart_from_an_empty_range():
    assert "min_position is not below max_position" in CODES["PLEM305"][1]
    assert "no position range" in CODES["PLEM313"][1]
    assert finding("PLEM313", "t", what="w", why="y", how="h").severity.value == "error"
