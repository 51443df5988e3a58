"""Who may use the robot's web endpoints (plem_runtime/bus/web_access.py): the Origin and
Host rules the bridge and the openpi server share, and the cap on connections."""

import socket

from plem_runtime.bus.web_access import WebAccess, normalize_origin, own_origins


def headers(**kw):
    return {k.replace("_", "-"): v for k, v in kw.items()}


def test_a_loopback_server_allows_its_own_origins_and_clients_without_one():
    access = WebAccess("127.0.0.1", 9090)
    assert own_origins("127.0.0.1", 9090) == {"http://127.0.0.1:9090", "http://localhost:9090",
                                               "http://[::1]:9090"}
    for h in ({}, headers(Origin="http://127.0.0.1:9090"), headers(Origin="http://localhost:9090"),
              headers(Origin="HTTP://LOCALHOST:9090/"), headers(Origin="http://[::1]:9090"),
              headers(Host="127.0.0.1:9090"), headers(Host="localhost:9999"),
              headers(Host="[::1]:9090")):
        assert access.refusal(h) is None, h


def test_a_foreign_origin_is_refused_with_a_reason_unless_listed():
    access = WebAccess("127.0.0.1", 9090)
    for origin in ("http://evil.example.com", "null", "http://127.0.0.1:8080",
                   "https://127.0.0.1:9090", "file://"):
        status, why = access.refusal(headers(Origin=origin))
        assert status == 403 and "origins" in why and "not allowed" in why, origin
    listed = WebAccess("127.0.0.1", 9090, ["http://robot-pc.local:9090", "http://ui.lan"])
    assert listed.refusal(headers(Origin="http://robot-pc.local:9090")) is None
    assert listed.refusal(headers(Origin="http://ui.lan:80")) is None
    assert listed.refusal(headers(Origin="http://evil.example.com"))[0] == 403


def test_a_rebound_name_is_refused_on_loopback():
    """DNS rebinding: a page whose name resolves to 127.0.0.1 sends its own Host."""
    access = WebAccess("127.0.0.1", 9090)
    status, why = access.refusal(headers(Host="evil.example.com:9090"))
    assert status == 421 and "evil.example.com" in why
    # a listed origin's host is answered
    assert WebAccess("127.0.0.1", 9090, ["http://robot.test:9090"]).refusal(
        headers(Host="robot.test:9090", Origin="http://robot.test:9090")) is None
    # beyond loopback (tokens are required there) any Host is answered
    assert WebAccess("0.0.0.0", 9090).refusal(headers(Host="robot-pc.local:9090")) is None


def test_a_wildcard_bind_allows_this_machines_names():
    origins = own_origins("0.0.0.0", 9090)
    assert "http://127.0.0.1:9090" in origins
    assert normalize_origin(f"http://{socket.gethostname()}:9090") in origins
    assert own_origins("10.1.2.3", 80) == {"http://10.1.2.3"}
