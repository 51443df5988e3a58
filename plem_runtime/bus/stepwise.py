"""A large JSON request decoded in steps, so that no call into C holds the GIL for long.

msgspec decodes in C and holds the GIL for the whole call. A 6 MB trajectory goal took
80-130 ms on the 2-core robot PC. Meanwhile every Python thread of the process stood still,
the controller manager's 1 kHz loop too: the RT driver braked its stream, and a running motion
aborted (issue 28, item 4). Here the request's one big list field (a goal's ``points``) is
found by a scan in which every C call covers at most :data:`WINDOW` bytes. Its items are
decoded in batches of about :data:`BATCH` bytes, and the rest of the object on its own (at
most :data:`REST_MAX` bytes). Between calls the GIL goes to whoever waits for it.

The result is the message a plain decode gives, or a ``msgspec.DecodeError`` /
``ValidationError`` naming the item (``$.points[17].positions[2]``). It is stricter only in
what no sane request has: an item over :data:`ITEM_MAX` bytes, the rest over
:data:`REST_MAX`, or the field given twice.
"""

from __future__ import annotations

import contextlib
import gc
import re
import threading
from typing import Any, TypeVar, get_args, get_type_hints

import msgspec

T = TypeVar("T")

#: bytes: the most one regular-expression call scans
WINDOW = 64 * 1024
#: bytes: the most one batch of items spans: it is matched and decoded in one call each
#: (about 1 ms on the robot PC)
BATCH = 16 * 1024
#: bytes: the largest item (a 7-joint point with positions, velocities and accelerations is
#: about 500 bytes)
ITEM_MAX = 64 * 1024
#: bytes: the largest rest of the object, decoded in one call (joint names, tolerances:
#: 4,000 names fit). It was 256 KiB: 7-10 ms of one call for tolerances or dense numbers
REST_MAX = ITEM_MAX
#: bytes: a request smaller than this is decoded in one call (no call reads more than an
#: item may be: 256 KiB of numbers, one point of 125,000 positions, held the GIL 7 ms)
STEPWISE_FROM = ITEM_MAX

_OUTER = re.compile(rb'[\[\]{}",]')  # at the list's own depth: commas part its items
_INNER = re.compile(rb'[\[\]{}"]')  # deeper: commas do not matter
_STRING_END = re.compile(rb'["\\]')
_SIMPLE_STRING = re.compile(rb'"[^"\\]{0,256}"')
_SPACE = frozenset(b" \t\r\n")
_ITEM_INDEX = re.compile(r"`\$\[(\d+)\]")


def _search(pattern: re.Pattern, raw: bytes, pos: int) -> int:
    """The index of ``pattern``'s next match at or after ``pos``, or -1."""
    n = len(raw)
    while pos < n:
        end = min(pos + WINDOW, n)
        hit = pattern.search(raw, pos, end)
        if hit:
            return hit.start()
        pos = end
    return -1


def _string_end(raw: bytes, pos: int) -> int:
    """The index after the string that opens at ``pos``."""
    simple = _SIMPLE_STRING.match(raw, pos)
    if simple:
        return simple.end()
    i = pos + 1
    while True:
        j = _search(_STRING_END, raw, i)
        if j < 0:
            raise msgspec.DecodeError(f"JSON is malformed: a string opened at byte {pos} "
                                      "never ends")
        if raw[j] == 0x5C:  # a backslash: the next byte is escaped
            i = j + 2
            continue
        return j + 1


def _skip_space(raw: bytes, pos: int) -> int:
    n = len(raw)
    while pos < n and raw[pos] in _SPACE:
        pos += 1
    return pos


def _locate(raw: bytes, field: str) -> tuple[int, int, list[tuple[int, int]]] | None:
    """Where the top-level object's list ``field`` is: (start, end, item spans), with
    raw[start:end] the list brackets included; None when the object has no such list."""
    want = field.encode()
    pos = _skip_space(raw, 0)
    if pos >= len(raw) or raw[pos] != 0x7B:  # "{"
        return None
    depth, pos = 1, pos + 1
    expect_key = True  # at depth 1: the next string is a key
    key = b""
    found = None
    while depth > 0:
        i = _search(_INNER if depth > 1 else _OUTER, raw, pos)
        if i < 0:
            raise msgspec.DecodeError("JSON is malformed: the object never ends")
        c = raw[i]
        if c == 0x22:  # a string
            end = _string_end(raw, i)
            if depth == 1 and expect_key:
                key = raw[i + 1:end - 1]
                if b"\\" in key and end - i < 1024:  # an escaped key: compare its value
                    key = msgspec.json.decode(raw[i:end]).encode()
                expect_key = False
                colon = _skip_space(raw, end)
                value = _skip_space(raw, colon + 1) if colon < len(raw) and \
                    raw[colon] == 0x3A else -1
                if key == want and 0 <= value < len(raw) and raw[value] == 0x5B:  # "["
                    if found is not None:
                        raise msgspec.DecodeError(f"`{field}` is given twice")
                    found = _items(raw, value)
                    pos = found[1]
                    continue
            pos = end
        elif c in (0x7B, 0x5B):  # { [
            depth += 1
            pos = i + 1
        elif c in (0x7D, 0x5D):  # } ]
            depth -= 1
            pos = i + 1
        else:  # a comma at depth 1: a key follows
            expect_key = True
            pos = i + 1
    return found


#: one item as a trajectory point is written: an object of numbers, lists of numbers and
#: short strings (its keys). No alternative can take another's bytes, so it matches in
#: linear time.
_ITEM = rb'\s*\{(?:[^{}\[\]"]++|"[^"\\]{0,64}+"|\[[^\[\]{}"]*+\])*+\}\s*'
#: as many such items, each followed by a comma, as a window holds
_RUN = re.compile(rb'(?:' + _ITEM + rb',)+')
_LAST = re.compile(_ITEM + rb'\]')


def _items(raw: bytes, start: int) -> tuple[int, int, list[tuple[int, int]]]:
    """The list opening at ``start``: (start, end, spans of whole items to decode in one
    call each, at most about :data:`BATCH` bytes)."""
    n = len(raw)
    spans = []
    pos = start + 1
    if raw[_skip_space(raw, pos):_skip_space(raw, pos) + 1] == b"]":  # an empty list
        return start, _skip_space(raw, pos) + 1, spans
    while True:
        run = _RUN.match(raw, pos, min(pos + BATCH, n))
        if run:  # whole items, each with its comma: one span without the last comma
            spans.append((pos, run.end() - 1))
            pos = run.end()
            continue
        last = _LAST.match(raw, pos, min(pos + ITEM_MAX + 1, n))
        if last:
            spans.append((pos, last.end() - 1))
            return start, last.end(), spans
        end, closes = _one_item(raw, pos)  # written otherwise: the general scan
        spans.append((pos, end))
        pos = end + 1
        if closes:
            return start, pos, spans


def _one_item(raw: bytes, pos: int) -> tuple[int, bool]:
    """The end of the item that starts at ``pos`` (the index of the comma or bracket after
    it), and whether the list closes there."""
    depth, first = 0, pos
    while True:
        i = _search(_OUTER if depth == 0 else _INNER, raw, pos)
        if i < 0:
            raise msgspec.DecodeError("JSON is malformed: a list never ends")
        if i - first > ITEM_MAX:
            raise msgspec.ValidationError(f"an item of the list at byte {first} is more "
                                          f"than {ITEM_MAX} bytes")
        c = raw[i]
        if c == 0x22:
            pos = _string_end(raw, i)
            continue
        pos = i + 1
        if c in (0x7B, 0x5B):
            depth += 1
        elif c in (0x7D, 0x5D):
            if depth == 0:  # the list's own "]"
                return i, True
            depth -= 1
        elif depth == 0:  # the comma after the item
            return i, False


def _item_type(type_: type, field: str) -> Any:
    hints = get_type_hints(type_)
    args = get_args(hints[field])
    if not args:
        raise TypeError(f"{type_.__name__}.{field} is not a list")
    return args[0]


_decoders: dict[tuple[type, str], tuple[msgspec.json.Decoder, msgspec.json.Decoder]] = {}


_paused = 0  # blocks in collector_paused() now
_was_enabled = True  # the collector's state before the first of them
_paused_lock = threading.Lock()


@contextlib.contextmanager
def collector_paused():
    """Python's cyclic collector off while the block runs (in any thread; nested and
    concurrent blocks count). Building many objects at once sets off full collections, each
    of which holds the GIL for as long as it walks every object: 20-60 ms here, on a goal of
    30,000 points. What a request builds is freed by reference counting; the collector's
    own schedule resumes after the block. (Not for a process whose loop runs the collector
    itself, rt.collector: no such process serves a stepwise key.)"""
    global _paused, _was_enabled
    with _paused_lock:
        if _paused == 0:
            _was_enabled = gc.isenabled()
            gc.disable()
        _paused += 1
    try:
        yield
    finally:
        with _paused_lock:
            _paused -= 1
            if _paused == 0 and _was_enabled:
                gc.enable()


#: items freed per step (freeing 20,000 points at once held the GIL for 10-17 ms)
RELEASE_STEP = 1024


def release(items: list) -> None:
    """Empty ``items`` a step at a time (the objects freed in each step, then the GIL free
    for others)."""
    while items:
        del items[-RELEASE_STEP:]


def decode_stepwise(raw: bytes, type_: type[T], field: str) -> T:
    """``raw`` (JSON) decoded as ``type_``, its list ``field`` item by item (see above)."""
    try:  # (Bus.serve pauses the collector around the request's whole life)
        return _decode(raw, type_, field)
    except RecursionError:  # as messages.decode: msgspec's own error for a deep nesting
        raise msgspec.DecodeError("the message nests too deeply") from None


def _decode(raw: bytes, type_: type[T], field: str) -> T:
    if len(raw) < STEPWISE_FROM:
        return msgspec.json.decode(raw, type=type_)
    decoders = _decoders.get((type_, field))
    if decoders is None:
        decoders = (msgspec.json.Decoder(type_),
                    msgspec.json.Decoder(list[_item_type(type_, field)]))
        _decoders[(type_, field)] = decoders
    whole, batch = decoders
    found = _locate(raw, field)
    if found is None:  # no such list: the plain decode says what is wrong
        if len(raw) > REST_MAX:
            raise msgspec.ValidationError(f"a request of {len(raw)} bytes without a "
                                          f"`{field}` list (at most {REST_MAX})")
        return whole.decode(raw)
    start, end, spans = found
    if start + 2 + len(raw) - end > REST_MAX:
        raise msgspec.ValidationError(f"the request without `{field}` is "
                                      f"{start + len(raw) - end} bytes, more than {REST_MAX}")
    rest = whole.decode(raw[:start] + b"[]" + raw[end:])
    if getattr(rest, field):  # the list given twice, once in a form the scan did not see
        raise msgspec.DecodeError(f"`{field}` is given twice")
    items: list = []
    for s, e in spans:
        first = len(items)
        try:
            items.extend(batch.decode(b"[" + raw[s:e] + b"]"))
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            message = _ITEM_INDEX.sub(lambda hit: f"`$.{field}[{first + int(hit[1])}]",
                                      str(exc))
            release(items)
            raise type(exc)(message) from None
    return msgspec.structs.replace(rest, **{field: items})
