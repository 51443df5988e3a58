"""The one percentile every figure of the runtime reports (loop period errors, cycle costs,
inference and command latencies, the benchmarks' tables).

Nearest rank, as monitoring tools report a p99 (Prometheus' summaries, HdrHistogram): the
q-th percentile of n values is the smallest value that at least q % of them do not exceed,
the ``ceil(q / 100 * n)``-th of the sorted values. It is always one of the measured values
(never an interpolation between two), q = 100 is the maximum, and q = 0 the minimum. An
empty series reports 0.0, as a status message with nothing measured yet.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence


def rank_index(n: int, q: float) -> int:
    """Index into ``n`` sorted values of their nearest-rank ``q``-th percentile (0 <= q <=
    100). ``q * n / 100`` is rounded to 9 decimals first, so that a float product such as
    99.9 * 1000 / 100 counts as the whole number it stands for."""
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"a percentile is between 0 and 100, not {q!r}")
    return max(0, math.ceil(round(q * n / 100.0, 9)) - 1)


def sorted_percentile(ordered: Sequence[float], q: float) -> float:
    """The ``q``-th percentile of values already sorted in ascending order."""
    if not ordered:
        return 0.0
    return float(ordered[rank_index(len(ordered), q)])


def percentile(values: Iterable[float], q: float) -> float:
    """The nearest-rank ``q``-th percentile of ``values`` (0.0 when there are none)."""
    return sorted_percentile(sorted(values), q)


def percentiles(values: Iterable[float], qs: Iterable[float]) -> tuple[float, ...]:
    """Several percentiles of ``values``, sorting them once."""
    ordered = sorted(values)
    return tuple(sorted_percentile(ordered, q) for q in qs)
