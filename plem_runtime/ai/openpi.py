"""The openpi policy protocol: msgpack-numpy frames over a WebSocket.

What an openpi client (``openpi-client`` on PyPI, ``WebsocketClientPolicy``) expects:

- on connect the server sends its metadata (a msgpack map);
- each request is a binary frame holding the observation dict, each reply a binary frame
  holding ``{"actions": float32 N x DOF, "server_timing": {"infer_ms": ...}}``;
- numpy arrays travel as ``{b"__ndarray__": True, b"data": <bytes>, b"dtype": "<f4",
  b"shape": [...]}`` and numpy scalars as ``{b"__npgeneric__": True, b"data", b"dtype"}``;
- on an error the server sends the traceback as a text frame, then closes with 1011;
- ``GET /healthz`` answers ``200 OK``; with an API key configured the upgrade request must
  carry ``Authorization: Api-Key <key>``.

Beyond openpi's own server, this one refuses a browser page of a foreign origin, and bounds
frames, queues and connections (:class:`OpenpiServer`).

Observation keys follow openpi's naming: ``observation/state`` (float32, DOF),
``observation/<name>`` for extra arrays (camera frames, force), ``prompt`` (a string).
This module holds both ends: :class:`OpenpiServer` (asyncio, inside the AI server) and
:class:`OpenpiClient` (blocking, for the ``remote_openpi`` policy).
"""

from __future__ import annotations

import asyncio
import hmac
import http
import logging
import time
from typing import Any, Callable

import msgpack
import numpy as np

from plem_runtime.ai.arrays import ArrayError, array_from_bytes, scalar_from
from plem_runtime.bus.web_access import ConnectionSlots, WebAccess
from plem_runtime.errors import RuntimeFault

log = logging.getLogger("plem.ai.openpi")

STATE_KEY = "observation/state"
PREFIX = "observation/"


# --- msgpack-numpy ------------------------------------------------------------------------
def _pack_default(obj: Any) -> Any:
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"unsupported dtype {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(),
                b"dtype": obj.dtype.str, b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def _unpack_hook(obj: dict) -> Any:
    """A peer's arrays and scalars, numeric only (:mod:`plem_runtime.ai.arrays`)."""
    if b"__ndarray__" in obj:
        return array_from_bytes(obj.get(b"data"), obj.get(b"dtype"), obj.get(b"shape"),
                                "__ndarray__")
    if b"__npgeneric__" in obj:
        return scalar_from(obj.get(b"data"), obj.get(b"dtype"), "__npgeneric__")
    return obj


def _no_ext(code: int, data: bytes) -> Any:
    raise ValueError(f"msgpack extension type {code} is not part of the openpi protocol")


def packb(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_pack_default)


def unpackb(data: bytes) -> Any:
    """A frame from a peer. Anything but msgpack-numpy of numeric arrays raises ValueError
    (:class:`~plem_runtime.ai.arrays.ArrayError` for an array), naming what was wrong."""
    try:
        return msgpack.unpackb(data, object_hook=_unpack_hook, ext_hook=_no_ext)
    except ArrayError:
        raise
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        # msgpack's own: truncated data, extra bytes, nesting too deep, a map key that
        # cannot be one
        raise ValueError(f"not a msgpack frame: {type(exc).__name__}: {exc}") from None


# --- the server ---------------------------------------------------------------------------
#: bytes: the largest frame either end reads. An observation is a state vector, a prompt and
#: a few camera frames (openpi's are 224 x 224 x 3 bytes; three 1280 x 720 RGB frames are
#: 8.3 MB); a reply is N x DOF floats. 64 MiB frames times websockets' queue of 16 let one
#: client hold a gigabyte.
MAX_FRAME_BYTES = 16 * 1024 * 1024
#: frames a connection buffers before the server stops reading from it (TCP pushes back):
#: the protocol is one request, one reply, so one waiting is all a client needs
MAX_QUEUE = 1
#: openpi connections at once: the robot's own runner and a few clients
MAX_CONNECTIONS = 4


class OpenpiServer:
    """Serves ``infer(obs_dict) -> reply_dict`` to openpi clients on ``host:port``.

    ``infer`` runs in a worker thread (a policy may take a while) and must return a dict
    with ``actions``; this adds ``server_timing``. ``metadata`` is sent on connect.

    Bounded: frames of at most ``max_message_bytes`` (a bigger one closes that client,
    1009), :data:`MAX_QUEUE` frame queued per client, ``max_connections`` clients (the one
    over is refused at the handshake, 503). Browsers' pages are strangers: a request with a
    foreign ``Origin`` is refused (403) unless ``origins`` names it
    (:mod:`plem_runtime.bus.web_access`)."""

    def __init__(self, infer: Callable[[dict], dict], metadata: dict, *,
                 host: str = "127.0.0.1", port: int = 8000, api_key: str | None = None,
                 max_message_bytes: int = MAX_FRAME_BYTES,
                 max_connections: int = MAX_CONNECTIONS,
                 origins: list[str] | tuple[str, ...] = ()) -> None:
        self.infer = infer
        self.metadata = metadata
        self.host, self.port = host, port
        self.api_key = api_key
        self.max_message_bytes = max_message_bytes
        self.access = WebAccess(host, port, origins)
        self.slots = ConnectionSlots(max_connections)
        self.clients = 0
        self.requests = 0
        self.errors = 0

    def _process_request(self, connection, request):
        try:
            return self._answer(connection, request)
        except LookupError:  # websockets' MultipleValuesError: which one would count?
            return connection.respond(http.HTTPStatus.BAD_REQUEST,
                                      "a header is given more than once\n")

    def _answer(self, connection, request):
        refusal = self.access.refusal(request.headers)
        if refusal is not None:
            log.warning("openpi: refused a request from %s: %s", connection.remote_address,
                        refusal[1])
            return connection.respond(refusal[0], refusal[1] + "\n")
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        if self.api_key:
            given = request.headers.get("Authorization", "")
            if not hmac.compare_digest(given.encode(), f"Api-Key {self.api_key}".encode()):
                return connection.respond(http.HTTPStatus.UNAUTHORIZED,
                                          "an 'Authorization: Api-Key <key>' header is "
                                          "required\n")
        if not self.slots.take(connection):
            status, why = self.slots.refusal()
            log.warning("openpi: refused a connection from %s: %s", connection.remote_address,
                        why)
            return connection.respond(status, why + "\n")
        return None

    async def _handler(self, ws) -> None:
        import websockets

        self.clients += 1
        loop = asyncio.get_running_loop()
        try:
            await ws.send(packb(self.metadata))
            prev_total = None
            while True:
                try:
                    raw = await ws.recv()
                except websockets.ConnectionClosed:
                    return
                start = time.monotonic()
                try:
                    if isinstance(raw, str):
                        raise ValueError("expected a binary msgpack frame, got text")
                    obs = unpackb(raw)
                    if not isinstance(obs, dict):
                        raise ValueError(f"expected a map of observations, got "
                                         f"{type(obs).__name__}")
                    t0 = time.monotonic()
                    reply = await loop.run_in_executor(None, self.infer, obs)
                    infer_ms = (time.monotonic() - t0) * 1000.0
                    reply = dict(reply)
                    timing = dict(reply.get("server_timing", {}))
                    timing["infer_ms"] = infer_ms
                    if prev_total is not None:
                        timing["prev_total_ms"] = prev_total * 1000.0
                    reply["server_timing"] = timing
                    await ws.send(packb(reply))
                    self.requests += 1
                    prev_total = time.monotonic() - start
                except websockets.ConnectionClosed:
                    return
                except Exception as exc:
                    # as openpi's server: a text frame with the error, then close (its client
                    # raises on a text frame). The text says what was wrong with the request,
                    # not the server's traceback (which told a stranger our internals).
                    self.errors += 1
                    text = f"openpi request failed: {type(exc).__name__}: {exc}"[:2000]
                    log.warning("%s", text)
                    try:
                        await ws.send(text)
                        await ws.close(code=1011, reason="Request failed. The reason is in "
                                                         "the previous frame.")
                    except websockets.ConnectionClosed:
                        pass
                    return
        finally:
            self.clients -= 1

    async def serve(self, stop: asyncio.Event, started: Callable[[], None] | None = None
                    ) -> None:
        from websockets.asyncio.server import serve

        async with serve(self._handler, self.host, self.port, compression=None,
                         max_size=self.max_message_bytes, max_queue=MAX_QUEUE,
                         process_request=self._process_request):
            if started is not None:
                started()
            await stop.wait()


# --- the client ---------------------------------------------------------------------------
class OpenpiError(RuntimeFault, RuntimeError):
    pass


class OpenpiClient:
    """A blocking openpi client that reconnects on the next call after a failure."""

    def __init__(self, uri: str, *, api_key: str | None = None, timeout: float = 2.0,
                 open_timeout: float = 1.0) -> None:
        self.uri = uri
        self.api_key = api_key
        self.timeout = timeout
        self.open_timeout = open_timeout
        self.metadata: dict | None = None
        self._ws = None

    def _connect(self) -> None:
        from websockets.sync.client import connect

        headers = {"Authorization": f"Api-Key {self.api_key}"} if self.api_key else None
        try:
            ws = connect(self.uri, compression=None, max_size=MAX_FRAME_BYTES,
                         additional_headers=headers, open_timeout=self.open_timeout)
        except Exception as exc:
            raise OpenpiError(f"cannot connect to {self.uri}: {exc}") from None
        ws.__enter__()  # a long-lived connection, closed by close(): enter it as a context
        try:
            metadata = unpackb(ws.recv(timeout=self.timeout))
            if not isinstance(metadata, dict):
                raise ValueError(f"a map, not {type(metadata).__name__}")
        except Exception as exc:
            ws.close()
            raise OpenpiError(f"{self.uri} sent no metadata: {exc}") from None
        self.metadata = metadata
        self._ws = ws

    def infer(self, obs: dict) -> dict:
        if self._ws is None:
            self._connect()
        try:
            self._ws.send(packb(obs))
            reply = self._ws.recv(timeout=self.timeout)
        except Exception as exc:
            self.close()
            raise OpenpiError(f"{self.uri}: {type(exc).__name__}: {exc}") from None
        if isinstance(reply, str):
            self.close()
            raise OpenpiError(f"the policy server failed:\n{reply}")
        try:  # a policy server is a peer too: its arrays are read as a client's are
            out = unpackb(reply)
        except ValueError as exc:
            self.close()
            raise OpenpiError(f"{self.uri}: a bad reply: {exc}") from None
        if not isinstance(out, dict) or "actions" not in out:
            raise OpenpiError(f"{self.uri}: the reply has no 'actions'")
        return out

    def close(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:
                pass
            self._ws = None
