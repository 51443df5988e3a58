"""The exception tree of plem_runtime/errors.py: every exception that leaves its module is in
it and drawn in the docstring, and a bus request's timeout and refusal are different types."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from conftest import wait_for

from plem_runtime import errors
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.errors import BusTimeout, PlemException, RequestRefused, ZenohError

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("plem_runtime", "nodes", "bringup")


def _exception_classes():
    """(module, class name) of every class the source defines that derives from an
    exception: found by walking the source, imported to ask Python its bases."""
    found = []
    for top in SOURCES:
        for path in sorted((ROOT / top).rglob("*.py")):
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            module = module.removesuffix(".__init__")
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ClassDef) and node.bases:
                    found.append((module, node.name))
    out = []
    for module, name in found:
        cls = getattr(importlib.import_module(module), name, None)
        if isinstance(cls, type) and issubclass(cls, BaseException):
            out.append((module, name, cls))
    return out


def test_the_tree_keeps_the_builtin_bases_callers_catch():
    from plem_runtime.control.trajectory import TrajectoryError
    from plem_runtime.description.urdf_model import UrdfError
    from plem_runtime.trusted_files import UntrustedFile

    assert issubclass(TrajectoryError, ValueError) and issubclass(UrdfError, ValueError)
    assert issubclass(UntrustedFile, OSError)
    assert str(TrajectoryError("a goal with 0 points", -1)) == "a goal with 0 points"


def test_a_timeout_and_a_refusal_are_different_bus_errors(router):
    server = Bus.open("errtree", connect=[router])
    client = Bus.open("errtree", connect=[router])
    try:
        # a controller manager that refuses every cancel: an error reply
        server.serve(keys.FJT_CANCEL, lambda req: (_ for _ in ()).throw(
            RuntimeError("goal g1 is not mine")), controller="refuser")
        # (the queryable reaches the client through the router: until then, no answer)
        def refusal():
            try:
                client.request(keys.FJT_CANCEL, m.CancelRequest(goal_id="g1"),
                               controller="refuser", timeout=2.0)
            except BusTimeout:
                return None
            except RequestRefused as exc:
                return exc
            raise AssertionError("the refuser accepted")
        refused = wait_for(refusal, timeout=20, what="the refuser's answer")
        assert "goal g1 is not mine" in refused.reason
        assert not isinstance(refused, BusTimeout)
        with pytest.raises(BusTimeout) as timeout:
            client.request(keys.FJT_CANCEL, m.CancelRequest(goal_id="g1"),
                           controller="nobody", timeout=0.3)
        assert not isinstance(timeout.value, RequestRefused)
        assert isinstance(timeout.value, ZenohError)  # one except still catches both
    finally:
        client.close()
        server.close()
def test_every_public_exception_is_in_the_tree_and_drawn():
    classes = _exception_classes()
    assert len(classes) > 20  # the walk found the source's exceptions
    drawn = errors.__doc__
    outside = [f"{mod}.{name}" for mod, name, cls in classes
               if not name.startswith("_") and not issubclass(cls, PlemException)]
    assert not outside, f"public exceptions outside the PlemException tree: {outside}"
    undrawn = [f"{mod}.{name}" for mod, name, cls in classes
               if not name.startswith("_") and f" {name}" not in drawn]
    assert not undrawn, f"exceptions missing from errors.py's drawn tree: {undrawn}"
    # where the drawing names a class's module, it is the module that defines it
    import re

    where = {name: module for name, module in re.findall(r"(\w+)\s+\(([\w.]+)\)", drawn)}
    moved = [f"{name}: drawn in {where[name]}, defined in {mod}" for mod, name, _ in classes
             if name in where and mod != f"plem_runtime.{where[name]}"]
    assert not moved, moved


