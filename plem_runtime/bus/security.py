"""The secure remote profile: TLS with mutual authentication, and the router's access control.

``plem security init --out DIR`` writes, with the ``cryptography`` package (no ``openssl``
command needed)::

    DIR/ca.pem  ca.key               the profile's own certificate authority (keep ca.key off
                                     the robot once the profile is made)
    DIR/router.pem  router.key       the router's certificate: SANs for localhost, 127.0.0.1
                                     and every --host
    DIR/router.json5                 the robot's router: TLS listener, mTLS, the ACL
    DIR/robot.json5                  the components' client config (role robot)
    DIR/operator.json5               for an operator's laptop (role operator)
    DIR/monitor.json5                for anyone who only watches (role monitor)

Each client config carries its certificate, key and the CA inline (base64), so one file is
all a remote party needs (it is a secret: mode 0600). Roles are the certificate's common
name, matched by the router's ``cert_common_names`` subjects.

The rules are generated from :data:`plem_runtime.bus.keys.CATALOGUE`, so a key cannot be added
without its rule. They follow what was measured on zenoh 1.10:

* ``default_permission: "deny"`` and an allow-list: with "allow" plus denies, a wildcard
  ``put("plem/**")`` got past the denies.
* A command is refused by not allowing ``query`` on **ingress** from the subject (a ``reply``
  deny would only hide the answer of a command already executed).
* A client sends a put only once the router has announced a subscriber, so publishers need
  ``declare_subscriber`` on egress.
* Liveliness has its own messages: ``liveliness_token`` ingress from the robot and egress to
  readers; ``declare_liveliness_subscriber`` and ``liveliness_query`` ingress from readers.
* Subjects are only certificate names: an allow on a broad subject (an interface, "all")
  would beat a deny anywhere else.
* Everyone is a ``client`` of the router; no component listens, so nobody can open a direct
  peer link around the router.
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import json
import re
from pathlib import Path

from plem_runtime import key_chunks
from plem_runtime.bus import keys
from plem_runtime.atomicio import write_all, write_atomic
from plem_runtime.errors import PlemError, UsageError

ROLES = ("robot", "operator", "monitor")
DEFAULT_LISTEN = "tls/127.0.0.1:7447"
FILES = ("ca.pem", "router.pem", "router.key", "router.json5", "robot.json5",
         "operator.json5", "monitor.json5")


# --- the rules ---------------------------------------------------------------------------
def key_expr(spec: keys.KeySpec, robot: str) -> str:
    """The catalogue template as a key expression: {robot} filled, other fields ``*``."""
    return re.sub(r"\{[a-z_]+\}", "*", spec.template.replace("{robot}", robot))


def _rule(rid: str, messages: list[str], flows: list[str], exprs: list[str]) -> dict:
    return {"id": rid, "messages": messages, "flows": flows, "permission": "allow",
            "key_exprs": sorted(set(exprs))}


def role_rules(role: str, robot: str = "*") -> list[dict]:
    """The allow rules of ``role`` for ``robot`` (``*``: any robot on this router)."""
    cat = keys.CATALOGUE
    out: list[dict] = []
    if role == "robot":
        # the components publish, subscribe, serve and ask every key of their robot
        every = [key_expr(s, robot) for s in cat]
        out.append(_rule("robot_data", ["put", "delete", "declare_subscriber", "query",
                                        "reply", "declare_queryable"],
                         ["ingress", "egress"], every))
        tokens = [key_expr(s, robot) for s in cat if s.kind == "token"]
        out.append(_rule("robot_tokens", ["liveliness_token", "declare_liveliness_subscriber",
                                          "liveliness_query"], ["ingress", "egress"], tokens))
        return out
    allowed = ("read",) if role == "monitor" else ("read", "command")
    streams = [key_expr(s, robot) for s in cat if s.kind == "pub" and s.role in allowed]
    queries = [key_expr(s, robot) for s in cat if s.kind == "query" and s.role in allowed
               and s is not keys.AI_POLICY_INFER]
    tokens = [key_expr(s, robot) for s in cat if s.kind == "token" and s.role in allowed]
    out.append(_rule(f"{role}_subscribe", ["declare_subscriber"], ["ingress"], streams))
    out.append(_rule(f"{role}_samples", ["put", "delete"], ["egress"], streams))
    out.append(_rule(f"{role}_ask", ["query"], ["ingress"], queries))
    out.append(_rule(f"{role}_answers", ["reply"], ["egress"], queries))
    out.append(_rule(f"{role}_watch_tokens", ["declare_liveliness_subscriber",
                                              "liveliness_query"], ["ingress"], tokens))
    out.append(_rule(f"{role}_tokens", ["liveliness_token"], ["egress"], tokens))
    if role == "operator":
        # a remote policy host (remote_zenoh) answers the AI server's inference queries
        host = [key_expr(keys.AI_POLICY_INFER, robot)]
        out.append(_rule("operator_policy_host", ["declare_queryable", "reply"], ["ingress"],
                         host))
        out.append(_rule("operator_policy_queries", ["query"], ["egress"], host))
    return out


def access_control(robot: str = "*") -> dict:
    rules, subjects, policies = [], [], []
    for role in ROLES:
        rr = role_rules(role, robot)
        rules += rr
        subjects.append({"id": f"{role}_cert", "cert_common_names": [role]})
        policies.append({"id": f"{role}_policy", "rules": [r["id"] for r in rr],
                         "subjects": [f"{role}_cert"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# --- certificates ------------------------------------------------------------------------
def _now():
    return datetime.datetime.now(datetime.timezone.utc)


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key) -> str:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption()).decode()


def _pem_cert(cert) -> str:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM).decode()


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "PLEM Runtime"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def make_ca(cn: str = "PLEM profile CA", days: int = 3650):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    key = _key()
    name = _name(cn)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(_now() - datetime.timedelta(minutes=5))
            .not_valid_after(_now() + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def issue(ca_key, ca_cert, cn: str, *, server: bool, sans: list[str] = (), days: int = 825):
    """A leaf certificate signed by the CA: ``server`` adds serverAuth and the SANs."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = _key()
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if server:
        usages.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
    b = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(_now() - datetime.timedelta(minutes=5))
         .not_valid_after(_now() + datetime.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
             ca_key.public_key()), critical=False))
    if sans:
        names = []
        for s in sans:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(s)))
            except ValueError:
                names.append(x509.DNSName(s))
        b = b.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return key, b.sign(ca_key, hashes.SHA256())


# --- configs -----------------------------------------------------------------------------
def _b64(text: str) -> str:
    return base64.b64encode(text.encode()).decode()


def router_config(folder: Path, listen: list[str], robot: str) -> dict:
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(folder / "ca.pem"),
            "listen_private_key": str(folder / "router.key"),
            "listen_certificate": str(folder / "router.pem"),
            # the router presents the same identity when it joins another host's router
            "connect_private_key": str(folder / "router.key"),
            "connect_certificate": str(folder / "router.pem"),
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }}},
        "access_control": access_control(robot),
    }


def client_config(ca_pem: str, cert_pem: str, key_pem: str, connect: list[str]) -> dict:
    return {
        "mode": "client",
        "connect": {"endpoints": connect},
        "listen": {"endpoints": []},  # no component or party listens: no link around the router
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate_base64": _b64(ca_pem),
            "connect_private_key_base64": _b64(key_pem),
            "connect_certificate_base64": _b64(cert_pem),
            "enable_mtls": True,  # without it the client's certificate is silently not sent
            "verify_name_on_connect": True,
        }}},
    }


def profile_robot(config: str | Path | None) -> str | None:
    """The robot a profile's config was made for (its ``// robot:`` line), if any."""
    if not config:
        return None
    try:
        head = Path(config).read_text()[:2000]
    except OSError:
        return None
    found = re.search(r"^// robot: (\S+)$", head, re.M)
    return found.group(1) if found and found.group(1) != "*" else None


def _header(role: str, robot: str = "*") -> str:
    what = {"router": "the robot's router (plem-launch zenoh_security:=<this folder>)",
            "robot": "the robot's components (plem-launch uses it; keep it on the robot)",
            "operator": "an operator: watch and command (goals, modes, controllers, AI)",
            "monitor": "watch only: state, diagnostics, status, logs, lists"}[role]
    return (f"// PLEM security profile: {what}.\n"
            f"// Generated by `plem security init`; the rules come from plem_runtime.bus.keys.\n"
            f"// robot: {robot}\n")


def init_profile(out: Path, *, robot: str | None, hosts: list[str], listen: list[str],
                 force: bool = False) -> list[Path]:
    """Write a profile into ``out``; refuses to replace one unless ``force`` (a new CA makes
    every config handed out before useless)."""
    out = out.resolve()
    if (out / "ca.pem").exists() and not force:
        raise UsageError(f"{out} already holds a security profile",
                         what="An empty or new --out folder",
                         why="A new CA would make every config handed out from it useless",
                         how="Choose another --out, or add --force to replace it")
    for ep in listen:
        if not ep.startswith("tls/"):
            raise UsageError(f"--listen {ep} is not a TLS endpoint",
                             what="tls/<host>:<port>", why="The profile only listens on TLS",
                             how=f"For example --listen {DEFAULT_LISTEN}")
    if robot is not None:  # a/b or * would open the rules to other robots' keys
        key_chunks.check(robot, "robot name", arg="--robot ", how="Give --robot <letters, digits and '_'>, or "
                                               "leave it out for a profile of any robot")
    robot_expr = robot or "*"
    ca_key, ca = make_ca(f"PLEM profile CA ({robot_expr})")
    sans = ["localhost", "127.0.0.1", *hosts]
    r_key, r_cert = issue(ca_key, ca, f"plem-router-{robot or 'any'}", server=True, sans=sans)
    ca_pem = _pem_cert(ca)
    files: dict[str, tuple[str, int]] = {
        "ca.pem": (ca_pem, 0o644), "ca.key": (_pem_key(ca_key), 0o600),
        "router.pem": (_pem_cert(r_cert), 0o644), "router.key": (_pem_key(r_key), 0o600),
        "router.json5": (_header("router", robot_expr) + json.dumps(router_config(out, listen,
                                                                     robot_expr), indent=2),
                         0o600),
    }
    port = listen[0].rpartition(":")[2]
    remote_host = hosts[0] if hosts else "localhost"
    for role in ROLES:
        k, c = issue(ca_key, ca, role, server=False)
        connect = [f"tls/localhost:{port}"] if role == "robot" else \
            [f"tls/{remote_host}:{port}"]
        conf = client_config(ca_pem, _pem_cert(c), _pem_key(k), connect)
        files[f"{role}.json5"] = (_header(role, robot_expr) + json.dumps(conf, indent=2), 0o600)
    try:
        return write_all(files, out)  # the whole profile, or nothing
    except OSError as exc:
        raise PlemError(f"Cannot write the profile into {out}", what="A writable --out folder",
                        why=exc.strerror or str(exc),
                        how="Choose another --out; nothing was written") from None


#: What reading a profile's router.json5 can raise.
UNREADABLE = (OSError, ValueError, KeyError)


def router_unreadable(title: str, folder, exc: Exception) -> UsageError:
    """The error for a profile whose router.json5 cannot be read or rewritten."""
    return UsageError(title, what="The router config `plem security init` wrote, readable "
                                  "and writable",
                      why=f"{type(exc).__name__}: {exc}",
                      how=f"Run `plem security init --out {folder} --force`")


def check_profile(folder: str | Path) -> Path:
    """The profile folder, or a WHAT/WHY/HOW error naming what is missing."""
    path = Path(folder).expanduser().resolve()
    missing = [f for f in FILES if not (path / f).is_file()]
    if missing:
        raise UsageError(f"zenoh_security:={folder} is not a security profile",
                         what="A folder made by `plem security init --out DIR`",
                         why=f"Missing: {', '.join(missing)}",
                         how=f"Run `plem security init --out {folder}`")
    try:
        stale = stale_rules(path)
    except UNREADABLE as exc:
        raise router_unreadable(f"zenoh_security:={folder}: router.json5 cannot be read",
                                folder, exc) from None
    if stale:
        raise UsageError(f"zenoh_security:={folder} has the access rules of an older version",
                         what="Rules for every key of this version's catalogue",
                         why=f"Its router would deny {', '.join(stale[:4])}"
                             f"{' and more' if len(stale) > 4 else ''}",
                         how=f"Run `plem security update --out {folder}` (rewrites the "
                             "router's rules, keeps the certificates)")
    return path


def _read(path: Path) -> tuple[str, dict]:
    """A generated config: its comment header and its JSON body."""
    text = path.read_text()
    start = text.index("{")
    return text[:start], json.loads(text[start:])


def router_listen(folder: Path) -> list[str]:
    return list(_read(folder / "router.json5")[1]["listen"]["endpoints"])


def stale_rules(folder: Path) -> list[str]:
    """Key expressions the current catalogue needs that the profile's rules lack (a profile
    made by an older version: its router would deny them)."""
    _, conf = _read(folder / "router.json5")
    robot = profile_robot(folder / "router.json5") or "*"
    current = access_control(robot)
    if conf.get("access_control") == current:
        return []
    have = {e for r in conf.get("access_control", {}).get("rules", []) for e in r["key_exprs"]}
    want = {e for r in current["rules"] for e in r["key_exprs"]}
    return sorted(want - have) or ["keys whose allowed messages or roles changed"]


def update_rules(folder: Path) -> bool:
    """Rewrite the router's access control from the current catalogue, keeping the
    certificates, the listeners and everything else; returns whether anything changed."""
    path = folder / "router.json5"
    header, conf = _read(path)
    robot = profile_robot(path) or "*"
    rules = access_control(robot)
    if conf.get("access_control") == rules:
        return False
    conf["access_control"] = rules
    write_atomic(path, header + json.dumps(conf, indent=2), mode=0o600)
    return True
