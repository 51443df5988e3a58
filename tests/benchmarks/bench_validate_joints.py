"""Benchmark: `plem validate-description` on a package with N extra actuated joints, declared
nowhere else (2N + 1 findings; not a test, prints figures).

    python tests/benchmarks/bench_validate_joints.py [N ...]

For each N (default 1000 2000 5000 10000): the wall time of the command as a process, the
size of its text output, and the in-process time of the check (validate) split into the
xacro expansions and the rest. Issue 28, item 9: 10,000 joints took 47 s and printed 7.8 MB,
40 s of it the file:line lookup of each finding, which scanned every source line.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from plem_runtime.description.builtin_robots import arm_spec
from plem_runtime.description.scaffold import render


def package(root: Path, n: int) -> Path:
    pkg = root / "bigbot_description"
    for rel, text in render(arm_spec("indy7_v2", robot="bigbot",
                                     package="bigbot_description")).items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)
    urdf = pkg / "urdf" / "bigbot.urdf.xacro"
    parent, extra = "tcp", []
    for i in range(n):
        extra.append(f'<link name="${{prefix}}x{i}"/><joint name="${{prefix}}xj{i}" '
                     f'type="revolute"><parent link="${{prefix}}{parent}"/>'
                     f'<child link="${{prefix}}x{i}"/><axis xyz="0 0 1"/>'
                     '<limit lower="-1" upper="1" velocity="1" effort="1"/></joint>')
        parent = f"x{i}"
    urdf.write_text(urdf.read_text().replace("  <xacro:include",
                                             "\n".join(extra) + "\n  <xacro:include", 1))
    return pkg


def main() -> int:
    from plem_runtime.description import loader

    sizes = [int(a) for a in sys.argv[1:]] or [1000, 2000, 5000, 10000]
    print(f"{'joints':>7} {'process s':>10} {'output':>10} {'validate s':>10} {'xacro s':>8}")
    for n in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            pkg = package(Path(tmp), n)
            t = time.perf_counter()
            out = subprocess.run([sys.executable, "-m", "plem_runtime", "validate-description",
                                  str(pkg)], capture_output=True, text=True)
            wall = time.perf_counter() - t
            spent = [0.0]
            expand = loader.expand

            def timed(*a, **kw):
                t0 = time.perf_counter()
                try:
                    return expand(*a, **kw)
                finally:
                    spent[0] += time.perf_counter() - t0

            loader.expand = timed
            try:
                t = time.perf_counter()
                loader.validate(str(pkg))
                inproc = time.perf_counter() - t
            finally:
                loader.expand = expand
            print(f"{n:>7} {wall:>10.2f} {len(out.stdout):>10} {inproc:>10.2f} "
                  f"{spent[0]:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
