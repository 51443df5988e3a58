"""Regenerate the README's generated tables: python tests/update_readme.py

- the key table, from plem_runtime.bus.keys;
- the launch argument table, from the declarations in plem_runtime.launch.arguments and the
  component registry (bringup/plem_launch.py);
- the topic and service tables, from the topic catalogue (plem_runtime.ros2.topics).
"""

from pathlib import Path

from plem_runtime.bus.keys import markdown_table

README = Path(__file__).resolve().parent.parent / "README.md"


def replace_table(text: str, header: str, table: str) -> str:
    """``text`` with the table that starts with ``header`` (up to a blank line) replaced."""
    start = text.index(header)
    end = text.index("\n\n", start)
    return text[:start] + table + text[end:]


def update_key_table(text: str) -> str:
    return replace_table(text, "| key | kind | message |", markdown_table())


def update_argument_table(text: str) -> str:
    from plem_runtime.launch import arguments
    from plem_runtime.launch.bringups import registry

    table = arguments.markdown_table(registry())
    return replace_table(text, table.splitlines()[0], table)


def update_topic_tables(text: str) -> str:
    """The bridge's and the bags' topics, and the bridge's services (the topic catalogue)."""
    from plem_runtime.ros2 import topics

    text = replace_table(text, "| ROS2 topic (bridge) |", topics.markdown_table())
    return replace_table(text, "| ROS2 service (bridge) |", topics.services_markdown_table())


if __name__ == "__main__":
    README.write_text(update_topic_tables(update_argument_table(update_key_table(
        README.read_text()))))
