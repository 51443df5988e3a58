"""Run inside a separate venv holding openpi-client (it pins numpy below 2): exercises the
AI server's openpi port exactly as an openpi user would, and prints what it saw as JSON.

    python openpi_client_check.py <host> <port> <dof> <api_key or "">
"""

import json
import sys
import urllib.request

import numpy as np
import websockets
from openpi_client import websocket_client_policy

host, port, dof, key = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] or None
out = {}
try:
    websocket_client_policy.WebsocketClientPolicy(host=host, port=port)
    out["without_key"] = "connected"
except Exception as exc:  # a configured key must be asked for
    out["without_key"] = f"{type(exc).__name__}: {exc}"
policy = websocket_client_policy.WebsocketClientPolicy(host=host, port=port, api_key=key)
out["metadata"] = policy.get_server_metadata()
reply = policy.infer({"observation/state": np.full(dof, 0.1, dtype=np.float32),
                      "observation/wrist_image": np.zeros((8, 8, 3), dtype=np.uint8),
                      "prompt": "hold still"})
out["shape"] = list(reply["actions"].shape)
out["dtype"] = str(reply["actions"].dtype)
out["first"] = reply["actions"][0].tolist()
out["timing"] = sorted(reply["server_timing"])
try:
    policy.infer({"observation/state": np.zeros(dof + 3, dtype=np.float32)})
    out["error"] = None
except RuntimeError as exc:
    out["error"] = str(exc)
try:
    policy._ws.recv(timeout=5)
    out["close_code"] = None
except websockets.ConnectionClosed as exc:
    out["close_code"] = exc.rcvd.code if exc.rcvd else None
out["healthz"] = urllib.request.urlopen(f"http://{host}:{port}/healthz", timeout=5).read() \
    .decode()
print(json.dumps(out))
