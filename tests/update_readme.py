"""Regenerate the README's key table from plem_runtime.bus.keys: python tests/update_readme.py"""

from pathlib import Path

from plem_runtime.bus.keys import markdown_table

README = Path(__file__).resolve().parent.parent / "README.md"

if __name__ == "__main__":
    text = README.read_text()
    start = text.index("| key | kind | message |")
    end = text.index("\n\n", start)
    README.write_text(text[:start] + markdown_table() + text[end:])
