"""Which xacro macro definition produced a <ros2_control> block, and why it won.

A wrapper package overrides a vendor's ros2_control macro by defining one of the same name.
That works when the vendor includes its ros2_control file at the top level of a file, and
silently fails when the vendor includes it inside a macro body: xacro reads that include on
every call of the enclosing macro, into the call's own scope, so the vendor's definition is
the innermost one and shadows the wrapper's. :func:`explain` turns what
:class:`~plem_runtime.description.xacro_expand.Expansion` recorded into one sentence a
finding can carry.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from plem_runtime.description.xacro_expand import Expansion, MacroDefinition, line_of


def _where_defined(d: MacroDefinition, show: Callable[[Path], str]) -> str:
    line = line_of(d.file, ("xacro:macro", f'"{d.name}"'), every=True) or \
        line_of(d.file, ("xacro:macro", f"'{d.name}'"), every=True)
    return f"{show(d.file)}:{line}" if line else show(d.file)


def explain(expansion: Expansion, show: Callable[[Path], str]) -> str | None:
    """A sentence naming the definition that emitted the <ros2_control> block, when more than
    one definition of that macro was read (a redefinition that lost); None otherwise."""
    for name, used_file in expansion.ros2_control_macros:
        definitions = expansion.macros.get(name, [])
        if len(definitions) < 2:
            continue
        winner = next((d for d in reversed(definitions) if d.file == used_file),
                      definitions[-1])
        losers = [d for d in definitions if d is not winner]
        text = (f"The <ros2_control> block comes from macro '{name}' as defined at "
                f"{_where_defined(winner, show)}")
        if winner.inside:
            outer = winner.inside[-1]
            outer_def = expansion.macros.get(outer, [])
            include_at = ""
            if outer_def:
                line = line_of(outer_def[-1].file, ("xacro:include", winner.file.name), every=True)
                include_at = f" ({show(outer_def[-1].file)}:{line})" if line else \
                    f" ({show(outer_def[-1].file)})"
            text += (f", which is included inside the body of macro '{outer}'{include_at}: "
                     f"each call of '{outer}' reads it again into its own scope, so it "
                     f"shadows the definition at "
                     + ", ".join(_where_defined(d, show) for d in losers))
        else:
            text += (", read after (and so replacing) the definition at "
                     + ", ".join(_where_defined(d, show) for d in losers))
        return text
    return None
