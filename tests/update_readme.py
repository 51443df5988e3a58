"""Regenerate the README's tables from their catalogues: python tests/update_readme.py"""

from pathlib import Path

from plem_runtime.bus.keys import markdown_table

README = Path(__file__).resolve().parent.parent / "README.md"


def replace_table(text: str, header: str, table: str) -> str:
    """``text`` with the Markdown table that starts with ``header`` replaced by ``table``."""
    start = text.index(header)
    end = text.index("\n\n", start)
    return text[:start] + table + text[end:]


def key_table(text: str) -> str:
    return replace_table(text, "| key | kind | message |", markdown_table())


def topic_table(text: str) -> str:
    """The bridge's and the bags' topics, and the bridge's services (the topic catalogue)."""
    from plem_runtime.ros2 import topics

    text = replace_table(text, "| ROS2 topic (bridge) |", topics.markdown_table())
    return replace_table(text, "| ROS2 service (bridge) |", topics.services_markdown_table())


if __name__ == "__main__":
    README.write_text(topic_table(key_table(README.read_text())))
