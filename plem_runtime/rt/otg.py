"""Ruckig's results, every one of them mapped: the one place that calls ``update`` and
``calculate`` for the runtime.

Ruckig reports a failure in three ways, and a caller that handles only one of them crashes
on the others (measured with ruckig 0.19.4):

- an invalid input raises ``RuckigError`` (a NaN target, a limit of 1e-12);
- a result the Python enum does not know raises ``ValueError`` ("-101 is not a valid
  Result"): -101 is ErrorTrajectoryDuration, a trajectory longer than ruckig's numerical
  limit of about 7.6e3 s (a 6 rad move at 0.03 % of the velocity limit, or a continuous
  joint sent 1e12 rad away);
- an error result the enum does know (ErrorInvalidInput, ErrorPositionalLimits, ...) is
  returned, not raised.

:func:`update` and :func:`calculate` turn all three, and any other exception from the
binding, into :class:`OtgError` with a reason a user can read, so that a caller has one
thing to catch. Pure logic over the ruckig binding: no I/O, safe in the RT loop.
"""

from __future__ import annotations

import re
from plem_runtime.errors import RuntimeFault

#: ruckig's result codes (ruckig/result.hpp), including those its Python enum lacks
RESULTS = {
    0: "Working",
    1: "Finished",
    -1: "Error",
    -100: "ErrorInvalidInput",
    -101: "ErrorTrajectoryDuration (the trajectory would be longer than ruckig's limit of "
          "about 7600 s)",
    -102: "ErrorPositionalLimits",
    -104: "ErrorZeroLimits",
    -110: "ErrorExecutionTimeCalculation",
    -111: "ErrorSynchronizationCalculation",
}


class OtgError(RuntimeFault):
    """Ruckig could not plan: ``code`` is its result code when one is known."""

    def __init__(self, reason: str, code: int | None = None) -> None:
        super().__init__(reason)
        self.code = code


def _failure(exc: BaseException) -> OtgError:
    text = str(exc).strip()
    match = re.search(r"(-?\d+) is not a valid Result", text)
    if match:
        code = int(match.group(1))
        return OtgError(f"ruckig result {code}: {RESULTS.get(code, 'unknown result')}", code)
    first = next((line for line in text.splitlines() if line.strip()), type(exc).__name__)
    first = first.removeprefix("[ruckig] ").strip().removesuffix("input:").strip(" ,:")
    return OtgError(f"ruckig refused the input: {first}")


def _checked(result) -> bool:
    code = int(result)
    if code == 1:
        return True
    if code == 0:
        return False
    raise OtgError(f"ruckig result {code}: {RESULTS.get(code, 'unknown result')}", code)


def update(otg, inp, out) -> bool:
    """One step of ruckig's online generator; True when the target is reached. Raises
    :class:`OtgError` for every failure."""
    try:
        result = otg.update(inp, out)
    except Exception as exc:  # RuckigError, ValueError for an unknown code, anything else
        raise _failure(exc) from None
    return _checked(result)


def calculate(otg, inp, trajectory) -> None:
    """Ruckig's offline calculation into ``trajectory``. Raises :class:`OtgError` for every
    failure."""
    try:
        result = otg.calculate(inp, trajectory)
    except Exception as exc:
        raise _failure(exc) from None
    _checked(result)
