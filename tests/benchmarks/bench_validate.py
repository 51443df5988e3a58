"""Benchmark: `plem validate-description` on a built-in robot (not a test; prints figures).

    python tests/benchmarks/bench_validate.py [package] [runs]

Prints the median and p95 wall time of the command as a process beside a baseline process
(``python -c "import xacro, yaml"``, interleaved run by run), the in-process time of the check
(validate), and what the imports cost. Targets: the process at most 2x the baseline, in
process at most 20 ms.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

from plem_runtime.percentiles import percentile


def pct(values, q):
    """The nearest-rank percentile, q as a fraction (0.95 for p95)."""
    return percentile(values, q * 100)


def main() -> int:
    package = sys.argv[1] if len(sys.argv) > 1 else "wim_description"
    runs = int(sys.argv[2]) if len(sys.argv) > 2 else 30
    cmd = [sys.executable, "-m", "plem_runtime", "validate-description", package]
    base_cmd = [sys.executable, "-c", "import xacro, yaml"]
    walls, base = [], []
    for _ in range(runs):  # interleaved: both see the same machine
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        walls.append(time.perf_counter() - t)
        t = time.perf_counter()
        subprocess.run(base_cmd, check=True, capture_output=True)
        base.append(time.perf_counter() - t)
    from plem_runtime.description.loader import validate  # noqa: E402  (timed separately below)
    validate(package)
    inproc = []
    for _ in range(runs * 3):
        t = time.perf_counter()
        validate(package)
        inproc.append(time.perf_counter() - t)
    no_probe = []
    for _ in range(runs * 3):
        t = time.perf_counter()
        validate(package, prefix_probe=False)
        no_probe.append(time.perf_counter() - t)

    def imp(module):
        out = subprocess.run([sys.executable, "-c", f"import time;t=time.perf_counter();"
                              f"import {module};print(time.perf_counter()-t)"],
                             capture_output=True, text=True, check=True)
        return float(out.stdout)

    print(f"package: {package}, {runs} process runs")
    ratio = statistics.median(walls) / statistics.median(base)
    print(f"process    median {statistics.median(walls) * 1e3:7.1f} ms   "
          f"p95 {pct(walls, .95) * 1e3:7.1f} ms   ({ratio:.1f}x the baseline; target 2x)")
    print(f"baseline   median {statistics.median(base) * 1e3:7.1f} ms   "
          f"p95 {pct(base, .95) * 1e3:7.1f} ms   (python -c \"import xacro, yaml\")")
    print(f"in-process median {statistics.median(inproc) * 1e3:7.1f} ms   "
          f"p95 {pct(inproc, .95) * 1e3:7.1f} ms   (target 20 ms)")
    print(f"  without the prefix probe: median {statistics.median(no_probe) * 1e3:.1f} ms")
    for module in ("plem_runtime.description.loader", "xacro", "msgspec", "yaml", "yourdfpy"):
        print(f"import {module:<26} {imp(module) * 1e3:7.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
