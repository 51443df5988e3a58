"""``plem eval``: N episodes of a policy against a robot launched with ``simulator:=mujoco``,
through the real stack (the AI server's runner, the safety filter, the controller, the RT
driver), each from the simulation's reset, judged by the scene's success check, one bag per
episode (:mod:`plem_runtime.ai.evaluation`)::

    plem eval wim --policy replay --params '{"file": "push.csv"}' -n 10 --time 20 --out runs/

It prints a table (episodes, success rate, safety-filter rejections, mean time), or with
``--json`` the same figures and every episode's for machines.
"""

from __future__ import annotations

import json
from pathlib import Path

from plem_runtime.errors import UsageError


def add_parser(sub) -> None:
    from plem_runtime.ai.evaluation import MAX_EPISODE_S, MAX_EPISODES
    from plem_runtime.cli.client_options import add_client_options

    p = sub.add_parser("eval", help="evaluate a policy on a simulated robot "
                                    "(simulator:=mujoco): N episodes, success rate, "
                                    "safety-filter rejections, one bag per episode")
    p.add_argument("robot")
    add_client_options(p)
    p.add_argument("--policy", required=True,
                   help="a policy the AI server hosts, or a policy type (replay, "
                        "remote_zenoh, remote_openpi, an installed plem.policies plugin)")
    p.add_argument("--params", default="{}", metavar="JSON",
                   help="the policy's parameters, a JSON object (e.g. '{\"name\": \"gpu\"}')")
    p.add_argument("--episodes", "-n", type=int, default=10,
                   help=f"episodes to run (default 10, at most {MAX_EPISODES})")
    p.add_argument("--time", type=float, default=30.0, dest="time_limit", metavar="S",
                   help=f"s an episode runs at most (default 30, at most {MAX_EPISODE_S:g})")
    p.add_argument("--out", "-o", help="a new folder for one bag per episode "
                                       "(episode_001, ...; default: no bags)")
    p.add_argument("--sensor", action="append", default=[], dest="sensors", metavar="NAME",
                   help="a sensor whose readings go into the observations (repeatable)")
    p.add_argument("--prompt", help="the prompt given to the policy")
    p.add_argument("--fps", type=float, default=30.0, help="observations per second")
    p.add_argument("--controller", default="arm_controller")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(run=run_eval)


def _params(text: str) -> dict:
    try:
        value = json.loads(text)
    except ValueError as exc:
        value = exc
    if not isinstance(value, dict):
        why = str(value) if isinstance(value, Exception) else f"a {type(value).__name__}"
        raise UsageError("--params is not a JSON object", what="The policy's parameters as "
                         "a JSON object", why=why,
                         how="For example --params '{\"file\": \"push.csv\"}'")
    return value


def run_eval(args) -> int:
    from plem_runtime.ai.evaluation import EvalConfig, Evaluator
    from plem_runtime.bus.session import check_robot
    from plem_runtime.client import RobotClient

    check_robot(args.robot)
    config = EvalConfig(robot=args.robot, policy=args.policy, params=_params(args.params),
                        episodes=args.episodes, time_limit=args.time_limit,
                        out=Path(args.out) if args.out else None, fps=args.fps,
                        controller=args.controller, sensors=list(args.sensors),
                        prompt=args.prompt)
    config.check()  # a bad option is said before any connection
    client = RobotClient(args.robot, connect=args.connect, config=args.config)
    try:
        evaluator = Evaluator(client, config)
        quiet = args.json

        def progress(e) -> None:
            if not quiet:
                print(f"episode {e.index}/{config.episodes}: {e.result} in {e.time_s:.1f} s"
                      + (f", {sum(e.rejected.values())} rejected" if e.rejected else ""),
                      flush=True)
        summary = evaluator.run(progress).as_dict()
    finally:
        client.close()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print_table(summary)
    return 0


def print_table(s: dict) -> None:
    """The episodes and the totals, as a rich table."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"plem eval: policy '{s['policy']}' on '{s['robot']}'")
    for col in ("episode", "result", "time s", "chunks", "rejected", "bag"):
        table.add_column(col, justify="right" if col in ("time s", "chunks") else "left")
    for e in s["per_episode"]:
        table.add_row(str(e["index"]), e["result"], f"{e['time_s']:.1f}", str(e["chunks"]),
                      _rejected(e["rejected"]), Path(e["bag"]).name if e["bag"] else "-")
    rate = "-" if s["success_rate"] is None else \
        f"{s['successes']}/{s['episodes']} ({100 * s['success_rate']:.0f}%)"
    table.add_section()
    table.add_row("all", rate, f"{s['mean_time_s']:.1f} mean", "",
                  _rejected(s["rejected"]), "")
    console = Console(width=max(100, Console().width))
    console.print(table)
    if s["success_rate"] is None:
        console.print("no success check in the scene: every episode ran to its time limit")


def _rejected(counts: dict) -> str:
    total = sum(counts.values())
    if not total:
        return "0"
    return f"{total} (" + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ")"
