"""The architecture, checked: the import contracts of pyproject.toml (import-linter), one
name per module, and every part saying what it owns and may import."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("ai", "bridge", "bus", "cli", "control", "description", "launch", "motion",
         "recordings", "ros2", "rt")


def lint_imports() -> Path:
    script = Path(sys.executable).parent / "lint-imports"
    assert script.is_file(), "import-linter is part of the test extra: pip install -e '.[test]'"
    return script


def test_import_contracts_hold():
    proc = subprocess.run([str(lint_imports()), "--no-cache"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout
    # every contract the design names is declared (a deleted one would pass silently)
    for name in ("never imports the component processes", "Nodes never import each other",
                 "never import zenoh", "never import zenoh, subprocess or the supervisor",
                 "Layers"):
        assert name in proc.stdout, name


def test_no_two_modules_share_a_name():
    seen: dict[str, Path] = {}
    clashes = []
    for tree in ("plem_runtime", "nodes"):
        for path in (ROOT / tree).rglob("*.py"):
            if path.name in ("__init__.py", "__main__.py"):
                continue
            if path.stem in seen:
                clashes.append(f"{seen[path.stem].relative_to(ROOT)} and {path.relative_to(ROOT)}")
            seen[path.stem] = path
    assert not clashes, clashes


def test_every_part_says_what_it_owns_and_may_import():
    for part in PARTS:
        init = ROOT / "plem_runtime" / part / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert "May import" in doc, f"{init.relative_to(ROOT)} names no imports it may make"


def test_the_source_tree_is_the_import_tree():
    """No install-time remapping: what a checkout holds at a path is what Python imports."""
    import configs
    import nodes
    import bringup
    import plem_runtime

    for module, folder in ((plem_runtime, "plem_runtime"), (nodes, "nodes"),
                           (configs, "configs"), (bringup, "bringup")):
        assert Path(module.__file__).resolve().parent == ROOT / folder
    assert "package-dir" not in (ROOT / "pyproject.toml").read_text()


def test_every_plem_command_is_in_the_lazy_table():
    """plem imports only the module of the command it runs (main.COMMANDS): the table must
    name every command the modules add, and each in the module that adds it."""
    from plem_runtime.cli import main

    full = main.build_parser()
    sub = next(a for a in full._actions if a.dest == "command")
    assert set(sub.choices) == set(main.COMMANDS)
    for command, module in main.COMMANDS.items():
        one = main.build_parser([command])
        assert command in next(a for a in one._actions if a.dest == "command").choices, module


#: The longest a function may be (issue 29: rooms small enough to live in)
MAX_FUNCTION_LINES = 80


def test_no_function_is_longer_than_a_room():
    """No function or method over MAX_FUNCTION_LINES lines (its def to its last line, the
    docstring included) in the library, the nodes and the bringups."""
    long, seen = [], 0
    for top in ("plem_runtime", "nodes", "bringup"):
        for path in sorted((ROOT / top).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    seen += 1
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} "
                                    f"({lines} lines)")
    assert seen > 500, seen  # the walk found the source's functions
    assert not long, "functions over 80 lines:\n" + "\n".join(long)


def test_no_module_imports_another_modules_private_names():
    """A name with a leading underscore is its module's own: another module that needs it
    needs it public (the CLI took operator_tools' _common, _session and _valid)."""
    taken = []
    for top in ("plem_runtime", "nodes", "bringup"):
        for path in sorted((ROOT / top).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and \
                        node.module.split(".")[0] in ("plem_runtime", "nodes", "bringup"):
                    taken += [f"{path.relative_to(ROOT)}:{node.lineno} {node.module}.{a.name}"
                              for a in node.names
                              if a.name.startswith("_") and not a.name.startswith("__")]
    assert not taken, taken
