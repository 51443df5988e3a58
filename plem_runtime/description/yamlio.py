"""Load a YAML config safely, with the line of every key, for user-facing findings.

- Safe loading only (no Python tags), plus the unit tags ROS description packages use:
  ``!degrees``, ``!radians``, ``!meters``, ``!millimeters``, ``!foot``, ``!inches`` (the
  same set xacro knows), whose value is a number or a small arithmetic expression with ``pi``.
- A file over :data:`MAX_BYTES`, binary content, or an alias bomb (a document whose expanded
  size passes :data:`MAX_NODES`) is refused with :class:`YamlLoadError`, never a traceback
  or an exhausted machine. So is a control character YAML does not allow (0x07, 0x1a),
  with its line.
- A key given twice in one mapping is an error that names both lines. PyYAML (and ROS2's
  parameter files through it) silently keeps the last, so a second ``joint0:`` entry could
  loosen a limit unseen.
"""

from __future__ import annotations

import ast
import math
import operator
from pathlib import Path
from typing import Any

import yaml
from plem_runtime.errors import MalformedFile

MAX_BYTES = 1024 * 1024
MAX_NODES = 200_000

UNIT_TAGS = {
    "!radians": 1.0, "!degrees": math.pi / 180.0,
    "!meters": 1.0, "!millimeters": 0.001, "!foot": 0.3048, "!inches": 0.0254,
}

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.USub: operator.neg, ast.UAdd: operator.pos,
        ast.Pow: operator.pow}


class YamlLoadError(MalformedFile, ValueError):
    def __init__(self, message: str, line: int | None = None) -> None:
        super().__init__(message)
        self.line = line


def eval_number(text: str) -> float:
    """A number or an arithmetic expression of numbers and ``pi``: ``-175``, ``pi/2``."""
    def ev(node: ast.AST) -> float:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        raise ValueError(f"not a number: {text!r}")

    if len(text) > 100:
        raise ValueError("expression too long")
    try:
        return ev(ast.parse(text.strip(), mode="eval"))
    except (SyntaxError, ZeroDivisionError, OverflowError) as exc:
        raise ValueError(f"not a number: {text!r}") from exc


class _Loader(yaml.SafeLoader):
    pass


def _unit(factor: float):
    def construct(loader: yaml.SafeLoader, node: yaml.Node) -> float:
        value = loader.construct_scalar(node)
        try:
            return eval_number(str(value)) * factor
        except ValueError as exc:
            raise yaml.constructor.ConstructorError(
                None, None, f"{node.tag} {value!r}: {exc}", node.start_mark) from None
    return construct


for _tag, _factor in UNIT_TAGS.items():
    _Loader.add_constructor(_tag, _unit(_factor))


class LineMap:
    """Line numbers (1-based) of the keys of a loaded document, by key path."""

    def __init__(self) -> None:
        self._lines: dict[tuple, int] = {}

    def line(self, *path: Any) -> int | None:
        """The line of the deepest known key along ``path``."""
        for n in range(len(path), 0, -1):
            line = self._lines.get(tuple(path[:n]))
            if line is not None:
                return line
        return None

    def _walk(self, node: yaml.Node, path: tuple, seen: set[int]) -> None:
        if id(node) in seen:
            return
        seen.add(id(node))
        if isinstance(node, yaml.MappingNode):
            first: dict[str, int] = {}  # this mapping's keys: a second one is an error
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode):
                    line = key.start_mark.line + 1
                    if key.value in first and key.tag != "tag:yaml.org,2002:merge":
                        raise YamlLoadError(f"the key '{key.value}' is given twice in one "
                                            f"mapping, at lines {first[key.value]} and "
                                            f"{line} (YAML loaders silently keep the last)",
                                            line)
                    first.setdefault(key.value, line)
                    p = path + (key.value,)
                    self._lines.setdefault(p, line)
                    self._walk(value, p, seen)
        elif isinstance(node, yaml.SequenceNode):
            for i, value in enumerate(node.value):
                p = path + (i,)
                self._lines.setdefault(p, value.start_mark.line + 1)
                self._walk(value, p, seen)


def _expanded_size(node: yaml.Node, memo: dict[int, int]) -> int:
    key = id(node)
    if key in memo:
        return memo[key]
    memo[key] = 1  # a recursive alias counts once; constructing it will fail anyway
    size = 1
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            size += _expanded_size(k, memo) + _expanded_size(v, memo)
    elif isinstance(node, yaml.SequenceNode):
        for v in node.value:
            size += _expanded_size(v, memo)
    memo[key] = size
    if size > MAX_NODES:
        raise YamlLoadError(f"the document expands to more than {MAX_NODES} nodes "
                            "(an alias bomb?)", node.start_mark.line + 1)
    return size


def loads(text: str) -> tuple[Any, LineMap]:
    """Parse YAML text; returns (data, line map). Raises YamlLoadError."""
    try:
        loader = _Loader(text)
    except yaml.reader.ReaderError as exc:  # a character YAML does not allow
        line = text.count("\n", 0, max(exc.position, 0)) + 1
        raise YamlLoadError(f"the character #x{exc.character:04x} is not allowed in YAML "
                            "(a control character)", line) from None
    try:
        node = loader.get_single_node()
        lines = LineMap()
        if node is None:
            return None, lines
        _expanded_size(node, {})
        lines._walk(node, (), set())  # raises on a duplicate key, before anything is built
        data = loader.construct_document(node)
        return data, lines
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = exc.problem or exc.context or "invalid YAML"
        raise YamlLoadError(problem, mark.line + 1 if mark else None) from None
    except yaml.YAMLError as exc:
        raise YamlLoadError(" ".join(str(exc).split())) from None
    except RecursionError:
        raise YamlLoadError("the document nests too deeply") from None
    finally:
        loader.dispose()


def load_file(path: Path) -> tuple[Any, LineMap]:
    """Read and parse a YAML file. Raises YamlLoadError (with OSError text) on any failure."""
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise YamlLoadError(f"cannot read the file: {exc.strerror or exc}") from None
    if len(raw) > MAX_BYTES:
        raise YamlLoadError(f"the file is larger than {MAX_BYTES // 1024} KiB")
    if b"\x00" in raw:
        raise YamlLoadError("the file is binary, not YAML text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise YamlLoadError(f"the file is not UTF-8 text (byte {exc.start})") from None
    return loads(text)
