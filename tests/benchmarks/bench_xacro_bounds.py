"""Benchmark: hostile xacro inputs against the expansion's bounds (not a test; prints figures).

    python tests/benchmarks/bench_xacro_bounds.py [case ...] [--timeout S] [--memory MiB]

Builds each hostile package in a temporary folder and expands it in a child process (the
child is killed after ``--timeout`` seconds, and its address space is capped at ``--memory``
MiB so a bomb cannot take the machine). Prints, per case: the wall time, the child's peak RSS
and how it ended (the first line of the error, "timeout", or "ok").

Cases: big_include (a 50 MB included file), yaml_bomb (an alias bomb through
xacro.load_yaml), flat_macro (a macro whose body is 10^5 elements), many_calls (10^5 calls of
a one-link macro), fifo_include (an included FIFO), zero_include (an include linked to
/dev/zero), dir_include (an included directory), compat_zero and compat_fifo
(PLEM_COMPAT_VERSION as a link to /dev/zero and as a FIFO, through discovery), cycle (a.xacro
-> b.xacro -> a.xacro).
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HEAD = '<?xml version="1.0"?>\n<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
TAIL = "\n</robot>\n"
PACKAGE_XML = "<package><name>bench_description</name></package>"


def _package(root: Path, top_body: str, files: dict[str, str] | None = None) -> Path:
    pkg = root / "bench_description"
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "package.xml").write_text(PACKAGE_XML)
    (pkg / "urdf" / "r.urdf.xacro").write_text(HEAD + top_body + TAIL)
    for rel, text in (files or {}).items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)
    return pkg


def big_include(root: Path) -> Path:
    pkg = _package(root, '<xacro:include filename="big.xacro"/>')
    with open(pkg / "urdf" / "big.xacro", "w") as f:
        f.write(HEAD)
        link = '<link name="l%d"/>\n'
        i = 0
        while f.tell() < 50_000_000:
            f.write("".join(link % (i + k) for k in range(1000)))
            i += 1000
        f.write(TAIL)
    return pkg


def yaml_bomb(root: Path) -> Path:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    return _package(root, '<xacro:property name="d" value="${xacro.load_yaml(\'bomb.yaml\')}"/>'
                          '<link name="${str(d)}"/>', {"urdf/bomb.yaml": "\n".join(lines)})


def flat_macro(root: Path) -> Path:
    body = "".join(f'<link name="l{i}"/>' for i in range(100_000))
    return _package(root, f'<xacro:macro name="m">{body}</xacro:macro><xacro:m/>')


def many_calls(root: Path) -> Path:
    calls = "".join(f'<xacro:m n="{i}"/>' for i in range(100_000))
    return _package(root, '<xacro:macro name="m" params="n"><link name="l${n}"/></xacro:macro>'
                    + calls)


def _special_include(root: Path, make) -> Path:
    pkg = _package(root, '<xacro:include filename="inc.xacro"/>')
    make(pkg / "urdf" / "inc.xacro")
    return pkg


def fifo_include(root: Path) -> Path:
    return _special_include(root, os.mkfifo)


def zero_include(root: Path) -> Path:
    return _special_include(root, lambda p: p.symlink_to("/dev/zero"))


def dir_include(root: Path) -> Path:
    return _special_include(root, lambda p: p.mkdir())


def compat_zero(root: Path) -> Path:
    pkg = _package(root, '<link name="a"/>')
    (pkg / "PLEM_COMPAT_VERSION").symlink_to("/dev/zero")
    return pkg


def compat_fifo(root: Path) -> Path:
    pkg = _package(root, '<link name="a"/>')
    os.mkfifo(pkg / "PLEM_COMPAT_VERSION")
    return pkg


def cycle(root: Path) -> Path:
    return _package(root, '<xacro:include filename="a.xacro"/>', {
        "urdf/a.xacro": HEAD + '<xacro:include filename="b.xacro"/>' + TAIL,
        "urdf/b.xacro": HEAD + '<xacro:include filename="a.xacro"/>' + TAIL})


CASES = {f.__name__: f for f in (big_include, yaml_bomb, flat_macro, many_calls, fifo_include,
                                 zero_include, dir_include, compat_zero, compat_fifo, cycle)}

CHILD = """
import sys
from pathlib import Path
from plem_runtime.errors import PlemError
pkg = Path(sys.argv[1])
try:
    if sys.argv[2].startswith("compat"):
        from plem_runtime.description.discovery import discover
        from plem_runtime.description.package_path import package_at
        _, found = discover(package_at(pkg))
        print("findings:", "; ".join(f.title for f in found) or "none")
    else:
        from plem_runtime.description.package_path import PackagePath
        from plem_runtime.description.xacro_expand import expand
        out = expand(pkg / "urdf" / "r.urdf.xacro", PackagePath(environ={}))
        print("ok:", len(out.xml), "characters")
except PlemError as exc:
    print("refused:", exc.title, "|", exc.why)
except BaseException as exc:
    print("crashed:", type(exc).__name__, str(exc)[:200])
"""


def run(name: str, timeout: float, memory_mib: int) -> None:
    with tempfile.TemporaryDirectory(prefix="bench_xbounds_") as tmp:
        pkg = CASES[name](Path(tmp))

        def cap():
            limit = memory_mib * 1024 * 1024
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))  # the child only

        start = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-c", CHILD, str(pkg), name],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                preexec_fn=cap)
        try:
            out, _ = proc.communicate(timeout=timeout)
            ended = (out.strip().splitlines() or ["(no output)"])[-1][:160]
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            out, _ = proc.communicate()
            ended = f"timeout after {timeout:.0f} s"
        wall = time.monotonic() - start
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f"{name:13s} {wall:7.2f} s  peak RSS <= {rss:7.0f} MiB  {ended}", flush=True)


def main() -> int:
    args = sys.argv[1:]
    timeout, memory = 60.0, 3072
    if "--timeout" in args:
        i = args.index("--timeout")
        timeout = float(args[i + 1])
        del args[i:i + 2]
    if "--memory" in args:
        i = args.index("--memory")
        memory = int(args[i + 1])
        del args[i:i + 2]
    for name in args or list(CASES):
        # one child per process of this script: RUSAGE_CHILDREN's peak is then this case's
        if len(args or CASES) > 1:
            subprocess.run([sys.executable, __file__, name, "--timeout", str(timeout),
                            "--memory", str(memory)])
        else:
            run(name, timeout, memory)
    return 0


if __name__ == "__main__":
    sys.exit(main())
