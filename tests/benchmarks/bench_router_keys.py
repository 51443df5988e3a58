"""What a Zenoh router keeps per key a client publishes on (issue 31, section 4).

    python tests/benchmarks/bench_router_keys.py            # 1000 keys per way
    python tests/benchmarks/bench_router_keys.py --keys 3000

A router (a process of its own, as plem-launch hosts it), a subscriber on ``bench/fb/**``
(the AI runner's on a goal's result, ``goal_id=*``) and a publisher that writes 9 samples on
each of ``--keys`` new keys (a goal's feedback), one way per run, each with a fresh router:
- the baseline: one declared publisher, on one key;
- a publisher declared per key and kept (Bus.publish before issue 31);
- a publisher declared per key and undeclared after its samples;
- a put per key, no publisher declared (Bus.publish for a ``{goal_id}`` key now).
It prints the router's RSS growth per 1000 keys. Memory, not speed: the figures hold on a
loaded machine. Measured (2 cores, eclipse-zenoh 1.10.2, 1000 keys): baseline +0.12 MB,
kept +3.25 MB, undeclared +3.17 MB, put +0.12 MB per 1000 keys (with 3000 keys: 2.98,
2.96 and 0.07 MB).
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time

ROUTER = """
import json, sys, time
import zenoh
c = zenoh.Config()
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(c)
print("up", flush=True)
sys.stdin.read()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def client(endpoint: str):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def one_way(way: str, n: int) -> float:
    """The router's RSS growth (MB per 1000 keys) for one way of publishing."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        router.stdout.readline()
        sub_session, pub_session = client(endpoint), client(endpoint)
        got = [0]
        sub = sub_session.declare_subscriber("bench/fb/**", lambda s: got.__setitem__(
            0, got[0] + 1))
        time.sleep(1.0)  # the subscriber's declaration reaches the publisher's session
        block = zenoh.CongestionControl.BLOCK
        fixed = pub_session.declare_publisher("bench/fb/fixed", congestion_control=block)
        kept = []
        before = rss_mb(router.pid)
        for i in range(n):
            key = f"bench/fb/{i:012x}"
            if way == "baseline":
                for _ in range(9):
                    fixed.put(b"x" * 300)
            elif way == "put":
                for _ in range(9):
                    pub_session.put(key, b"x" * 300, congestion_control=block)
            else:
                pub = pub_session.declare_publisher(key, congestion_control=block)
                for _ in range(9):
                    pub.put(b"x" * 300)
                if way == "undeclared":
                    pub.undeclare()
                else:
                    kept.append(pub)
        time.sleep(1.0)
        grown = (rss_mb(router.pid) - before) / n * 1000
        sub.undeclare()
        pub_session.close()
        sub_session.close()
        print(f"  {way:<12} {grown:+6.2f} MB per 1000 keys ({got[0]} samples delivered)",
              flush=True)
        return grown
    finally:
        router.stdin.close()
        router.wait(10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keys", type=int, default=1000)
    args = parser.parse_args()
    print(f"router RSS growth, {args.keys} keys, 9 samples of 300 B each:")
    for way in ("baseline", "kept", "undeclared", "put"):
        one_way(way, args.keys)
    return 0


if __name__ == "__main__":
    sys.exit(main())
