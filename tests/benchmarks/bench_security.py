"""Benchmark: the cost of the security profile. A joint-state sized sample makes a round trip
through the router (client -> router -> echo client -> router -> client), once over plain TCP
without access control and once over TLS with mTLS and the profile's ACL, in one run.

    python tests/benchmarks/bench_security.py [--n 2000]

Measured here before: TLS adds about 30 to 45 us at p50 to a round trip.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import msgspec

from plem_runtime.bus import messages as m
from plem_runtime.bus import security
from plem_runtime.bus.session import open_session
from plem_runtime.percentiles import percentile

from bench_common import free_port

ROBOT = "bench"
ECHO = textwrap.dedent("""
    import sys, threading
    from plem_runtime.bus.session import open_session
from plem_runtime.percentiles import percentile
    s = open_session("client", connect=[sys.argv[1]], user_config=sys.argv[2] or None)
    pub = s.declare_publisher("plem/bench/robot_state")
    sub = s.declare_subscriber("plem/bench/joint_states", lambda x: pub.put(x.payload))
    print("ready", flush=True)
    sys.stdin.read()
    s.close()
""")



def payload() -> bytes:
    return msgspec.json.encode(m.JointState(
        stamp=time.time(), name=[f"joint{i}" for i in range(6)], position=[0.123456789] * 6,
        velocity=[0.0] * 6, effort=[1.5] * 6))


def round_trips(endpoint: str, router_conf, client_conf, n: int) -> list[float]:
    router = open_session("router", listen=[endpoint], user_config=router_conf)
    connect = endpoint.replace("127.0.0.1", "localhost") if client_conf else endpoint
    echo = subprocess.Popen([sys.executable, "-c", ECHO, connect, str(client_conf or "")],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout.readline().strip() == "ready"
        s = open_session("client", connect=[connect], user_config=client_conf)
        got = threading.Event()
        sub = s.declare_subscriber("plem/bench/robot_state", lambda x: got.set())
        pub = s.declare_publisher("plem/bench/joint_states")
        data = payload()
        # until the echo's subscriber is known through the router
        deadline = time.monotonic() + 10
        while not got.is_set() and time.monotonic() < deadline:
            pub.put(data)
            got.wait(0.05)
        out = []
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            pub.put(data)
            if not got.wait(1.0):
                continue
            out.append(time.perf_counter() - t0)
            time.sleep(0.002)
        sub.undeclare()
        s.close()
        return out
    finally:
        echo.stdin.close()
        echo.wait(10)
        router.close()


def pct(xs: list[float], q: float) -> float:
    """The nearest-rank percentile, q as a fraction (0.99 for p99)."""
    return percentile(xs, q * 100)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        port_tls, port_tcp = free_port(), free_port()
        folder = Path(tmp) / "profile"
        security.init_profile(folder, robot=ROBOT, hosts=[],
                              listen=[f"tls/127.0.0.1:{port_tls}"])
        results = {}
        for name, ep, rc, cc in (
                ("tcp", f"tcp/127.0.0.1:{port_tcp}", None, None),
                ("tls+mtls+acl", f"tls/127.0.0.1:{port_tls}", folder / "router.json5",
                 folder / "robot.json5")):
            rtt = round_trips(ep, rc, cc, args.n)
            results[name] = rtt
            print(f"{name:<13} round trip over {len(rtt)} samples: p50 "
                  f"{pct(rtt, 0.5) * 1e6:7.1f} us  p99 {pct(rtt, 0.99) * 1e6:7.1f} us  "
                  f"mean {statistics.mean(rtt) * 1e6:7.1f} us")
        d50 = (pct(results["tls+mtls+acl"], 0.5) - pct(results["tcp"], 0.5)) * 1e6
        d99 = (pct(results["tls+mtls+acl"], 0.99) - pct(results["tcp"], 0.99)) * 1e6
        print(f"TLS + mTLS + ACL adds {d50:+.1f} us at p50, {d99:+.1f} us at p99 per round trip")
    return 0


if __name__ == "__main__":
    sys.exit(main())
