"""Arrays made from a peer's bytes: an openpi frame (from a client, or from a remote policy
server), a sensor's reading, an observation's extras. Numeric only, sized by their shape.

``np.ndarray(buffer=..., dtype=<the peer's>)`` with the dtype ``|O`` turned a client's bytes
into object pointers, and one frame killed the AI server with SIGSEGV (issue 27). So a
peer's dtype is read here and nowhere else: bool, int, uint and float (any fixed byte order:
``<f4``, ``>i2``, ``|u1``), never an object, a string, a void or structured record, a
datetime, a complex number or a sub-array. The bytes are read with ``np.frombuffer`` (which
never makes objects), and their count must be exactly what the shape and the dtype need.
A bool array is normalised (a byte other than 0 or 1 is True), so no non-canonical bool
reaches a policy.

Everything refused raises :class:`ArrayError` (a ``ValueError``) naming what was wrong.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from plem_runtime.errors import InvalidInput

#: numpy kinds a peer may send: bool, signed and unsigned integers, floats
NUMERIC_KINDS = "biuf"
#: the longest dtype text read (``float64`` and ``<f8`` are 7 and 3 characters)
MAX_DTYPE_TEXT = 16
#: dimensions of a peer's array (numpy allows 64; an image is 3, a batch of them 4)
MAX_DIMS = 8
#: the largest extent of one dimension: an array of zero elements may have others
#: (``(0, 2**40)``), which would overflow the size arithmetic of code that trusts them
MAX_EXTENT = 2 ** 31 - 1


class ArrayError(InvalidInput, ValueError):
    """A peer's array that is not a numeric array its bytes describe."""


def numeric_dtype(spec: Any, where: str = "dtype") -> np.dtype:
    """The numpy dtype a peer named, when it is numeric (:data:`NUMERIC_KINDS`)."""
    if not isinstance(spec, str) or not spec or len(spec) > MAX_DTYPE_TEXT:
        raise ArrayError(f"{where}: a numeric dtype as text ('<f4', 'uint8'), not "
                         f"{_brief(spec)}")
    try:
        dtype = np.dtype(spec)
    except (TypeError, ValueError, SyntaxError) as exc:
        raise ArrayError(f"{where}: {spec!r} is not a numpy dtype ({exc})") from None
    if dtype.kind not in NUMERIC_KINDS or dtype.fields is not None or \
            dtype.subdtype is not None or dtype.hasobject:
        raise ArrayError(f"{where}: {spec!r} is not allowed; only bool, int, uint and float "
                         "dtypes are read (never objects, strings, records or sub-arrays)")
    return dtype


def _shape(shape: Any, where: str) -> tuple[int, ...]:
    if not isinstance(shape, (list, tuple)) or len(shape) > MAX_DIMS or not all(
            isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= MAX_EXTENT
            for d in shape):
        raise ArrayError(f"{where}: a list of at most {MAX_DIMS} extents between 0 and "
                         f"{MAX_EXTENT}, not {_brief(shape)}")
    return tuple(shape)


def array_from_bytes(data: Any, dtype: Any, shape: Any, where: str = "array") -> np.ndarray:
    """A read-only numeric array over ``data`` (bytes), checked against ``dtype`` and
    ``shape`` (C order)."""
    dt = numeric_dtype(dtype, f"{where}.dtype")
    dims = _shape(shape, f"{where}.shape")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ArrayError(f"{where}.data: bytes, not {_brief(data)}")
    count = 1
    for d in dims:
        count *= d
    if len(data) != count * dt.itemsize:
        raise ArrayError(f"{where}: {len(data)} bytes for shape {list(dims)} of {dt.str} "
                         f"({count * dt.itemsize} bytes)")
    arr = np.frombuffer(data, dtype=dt).reshape(dims)
    if dt.kind == "b":
        arr = arr.view(np.uint8) != 0
    return arr


def scalar_from(value: Any, dtype: Any, where: str = "scalar") -> np.generic:
    """A numpy scalar of a numeric ``dtype`` from a plain number."""
    dt = numeric_dtype(dtype, f"{where}.dtype")
    if not isinstance(value, (bool, int, float)):
        raise ArrayError(f"{where}.data: a number, not {_brief(value)}")
    try:
        return dt.type(value)
    except (OverflowError, ValueError, TypeError) as exc:
        raise ArrayError(f"{where}: {value!r} does not fit {dt.str} ({exc})") from None


def numeric_array(value: Any, where: str = "array") -> np.ndarray:
    """``value`` (an array, a numpy scalar or a list of numbers) as a numeric array: a list
    of strings or of mixed things would otherwise become an object or a string array."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ArrayError(f"{where}: not an array of numbers ({exc})") from None
    if arr.dtype.kind not in NUMERIC_KINDS or arr.dtype.fields is not None:
        raise ArrayError(f"{where}: an array of numbers (bool, int, uint, float), not "
                         f"{arr.dtype.str}")
    return arr


def _brief(value: Any) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text[:40]}{'...' if len(text) > 40 else ''}"
