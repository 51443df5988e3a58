"""Parse XML into ElementTree elements and remember each element's source line.

``xml.etree`` does not keep line numbers, and findings should say where in a file they are.
This drives expat directly (as ElementTree does) and records the line of each start tag.
Entity expansion limits are expat's own (billion-laughs protection, expat >= 2.4).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
import xml.parsers.expat
from dataclasses import dataclass, field
from plem_runtime.errors import MalformedFile


class XmlSyntaxError(MalformedFile, ValueError):
    def __init__(self, message: str, line: int | None, column: int | None) -> None:
        super().__init__(message)
        self.line = line
        self.column = column


@dataclass
class XmlDoc:
    root: ET.Element
    _lines: dict[int, int] = field(default_factory=dict, repr=False)

    def line(self, element: ET.Element) -> int | None:
        return self._lines.get(id(element))


def parse(text: str | bytes) -> XmlDoc:
    """Parse ``text``; raises XmlSyntaxError with the line and column of the first error."""
    builder = ET.TreeBuilder()
    lines: dict[int, int] = {}
    parser = xml.parsers.expat.ParserCreate(namespace_separator="}")
    parser.buffer_text = True

    def start(tag: str, attrs: dict) -> None:
        if "}" in tag:
            tag = "{" + tag
        attrs = {("{" + k if "}" in k else k): v for k, v in attrs.items()}
        el = builder.start(tag, attrs)
        lines[id(el)] = parser.CurrentLineNumber

    def end(tag: str) -> None:
        builder.end("{" + tag if "}" in tag else tag)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError as exc:
        raise XmlSyntaxError(xml.parsers.expat.ErrorString(exc.code), exc.lineno,
                             exc.offset) from None
    except (ValueError, TypeError, UnicodeError) as exc:
        raise XmlSyntaxError(str(exc), None, None) from None
    root = builder.close()
    if root is None:
        raise XmlSyntaxError("no element found", 1, 0)
    return XmlDoc(root, lines)
