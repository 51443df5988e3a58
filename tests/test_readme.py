"""The README is a promise: its first block holds the two commands CI runs, and its key table
is the catalogue's."""

import re

from plem_runtime.bus.keys import markdown_table
from conftest import ROOT

README = (ROOT / "README.md").read_text()


def first_block() -> list[str]:
    block = re.search(r"```sh\n(.*?)```", README, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_first_block_has_exactly_the_two_commands():
    install_and_run, tests = first_block()
    assert "pip install" in install_and_run and "plem" in install_and_run.split("&&")[-1]
    assert "pytest" in tests


def test_ci_runs_the_readme_commands_as_written():
    """.ci/run reads both commands from the README's first sh block and runs them as they
    are, from the checkout root (no cd elsewhere)."""
    import subprocess

    ci = (ROOT / ".ci" / "run").read_text()
    extract = re.search(r"mapfile -t commands < <\((awk .*?)\)\n", ci).group(1)
    got = subprocess.run(["bash", "-c", extract], cwd=ROOT, capture_output=True, text=True,
                         timeout=30).stdout.splitlines()
    assert got == first_block()
    assert 'bash -c "$run_robot"' in ci and 'bash -c "$run_tests"' in ci
    assert not re.search(r"^\s*cd (?!\"\$\(dirname)", ci, re.M), "CI must not cd elsewhere"


def test_key_table_is_the_catalogue():
    assert markdown_table() in README, "run: python tests/update_readme.py"


def test_argument_table_is_the_declarations():
    from plem_runtime.launch.arguments import markdown_table as argument_table
    from plem_runtime.launch.bringups import registry

    assert argument_table(registry()) in README, "run: python tests/update_readme.py"


#: Where the README and the hazard log give RestartPolicy's numbers: a pattern, and the
#: fields its groups are.
RESTART_NUMBERS = [
    (r"\(([\d.]+) s doubling to ([\d.]+) s\)", ("backoff_initial", "backoff_max")),
    (r"at most (\d+)(?: times)? in ([\d.]+) s", ("max_restarts", "window")),
    (r"SIGKILL, ([\d.]+) s apart", ("stop_timeout",)),
    (r"`stop_timeout` \(([\d.]+) s\)", ("stop_timeout",)),
]


def test_the_restart_numbers_written_are_restart_policys():
    """The numbers are RestartPolicy's defaults; the prose that repeats them is held to
    them, wherever it says them."""
    from plem_runtime.launch.restart_policy import RestartPolicy

    policy = RestartPolicy()
    texts = README + (ROOT / "docs" / "safety.md").read_text()
    for pattern, names in RESTART_NUMBERS:
        found = re.findall(pattern, texts)
        assert found, pattern
        for groups in found:
            groups = groups if isinstance(groups, tuple) else (groups,)
            assert [float(g) for g in groups] == [getattr(policy, n) for n in names], \
                (pattern, groups)


def test_topic_and_service_tables_are_the_topic_catalogue():
    from plem_runtime.ros2 import topics

    assert topics.markdown_table() in README, "run: python tests/update_readme.py"
    assert topics.services_markdown_table() in README, "run: python tests/update_readme.py"
