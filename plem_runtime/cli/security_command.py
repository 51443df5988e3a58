"""``plem security init --out DIR [--robot NAME] [--host H ...] [--listen EP] [--force]``:
make the secure remote profile (CA, certificates, the router's config with TLS, mTLS and the
access control, one client config per role). See :mod:`plem_runtime.bus.security`."""

from __future__ import annotations

from pathlib import Path

from plem_runtime.bus import security


def add_parser(sub) -> None:
    p = sub.add_parser("security", help="the secure remote profile (TLS, mTLS, access control)")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    init = actions.add_parser(
        "init", help="generate a CA, certificates, the router config and one config per role",
        description="Generate a security profile for plem-launch zenoh_security:=DIR. Roles: "
                    "robot (the components), operator (watch and command), monitor (watch).")
    init.add_argument("--out", required=True, help="the profile folder to create")
    init.add_argument("--robot", help="limit the rules to this robot (default: any robot)")
    init.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                      help="a name or address remote parties use to reach the robot (a SAN "
                           "of the router's certificate; the first is in the client configs)"
                           "; repeatable")
    init.add_argument("--listen", action="append", metavar="ENDPOINT",
                      help=f"where the router listens (default {security.DEFAULT_LISTEN}; "
                           "tls/0.0.0.0:7447 for the network)")
    init.add_argument("--force", action="store_true", help="replace an existing profile")
    init.set_defaults(run=run_init)
    up = actions.add_parser(
        "update", help="rewrite a profile's router rules from this version's key catalogue",
        description="After an upgrade that added keys: the certificates and client configs "
                    "stay as they are.")
    up.add_argument("--out", required=True, help="the profile folder")
    up.set_defaults(run=run_update)


def run_update(args) -> int:
    folder = Path(args.out).expanduser().resolve()
    if not (folder / "router.json5").is_file():
        security.check_profile(folder)  # names what is missing
    try:
        changed = security.update_rules(folder)
    except security.UNREADABLE as exc:
        raise security.router_unreadable(f"Cannot update {args.out}/router.json5", args.out,
                                         exc) from None
    if changed:
        print(f"updated the router's rules in {args.out}/router.json5; restart the robot")
    else:
        print(f"{args.out}: the rules are current")
    return 0


def run_init(args) -> int:
    listen = args.listen or [security.DEFAULT_LISTEN]
    written = security.init_profile(Path(args.out), robot=args.robot, hosts=args.host,
                                    listen=listen, force=args.force)
    folder = written[0].parent
    print(f"security profile written to {args.out} (certificates made with the cryptography "
          f"package):")
    for path in written:
        print(f"  {path.name}")
    print(f"router listens on {', '.join(listen)}; rules for robot "
          f"'{args.robot or '*'}'")
    print(f"start the robot:   plem-launch zenoh_security:={args.out}")
    print(f"watch it:          plem monitor --config {args.out}/monitor.json5")
    print(f"hand operators:    {args.out}/operator.json5 (a secret: it holds their key)")
    print(f"keep {folder.name}/ca.key off the robot once the profile is made")
    return 0
