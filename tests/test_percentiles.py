"""The one percentile of the runtime: nearest rank, checked against values worked by hand
(small series, q = 0 and q = 100, and the series where the three formulas it replaced gave
three different answers)."""

import pytest

from plem_runtime.percentiles import percentile, percentiles, rank_index, sorted_percentile


def test_nearest_rank_of_one_to_ten():
    values = [7, 3, 10, 1, 5, 9, 2, 8, 4, 6]  # 1..10, unsorted
    assert percentile(values, 50) == 5.0  # 5 of the 10 do not exceed 5
    assert percentile(values, 51) == 6.0
    assert percentile(values, 90) == 9.0
    assert percentile(values, 99) == 10.0
    assert percentile(values, 100) == 10.0
    assert percentile(values, 0) == 1.0
    assert percentile(values, 10) == 1.0
    assert percentile(values, 10.5) == 2.0


def test_one_to_a_hundred_and_a_thousand():
    # the replaced formulas: sorted()[int(n * 0.99)] said 100, round(q/100 * (n-1)) said 99
    # for p99 and 50 for p50; nearest rank says 99 and 50
    hundred = list(range(1, 101))
    assert percentile(hundred, 99) == 99.0
    assert percentile(hundred, 50) == 50.0
    thousand = list(range(1, 1001))
    assert percentile(thousand, 99.9) == 999.0  # 99.9 * 1000 / 100 is whole, not 999.0000001
    assert percentile(thousand, 99) == 990.0


def test_small_series():
    assert percentile([4.5], 0) == percentile([4.5], 50) == percentile([4.5], 100) == 4.5
    assert percentile([2, 1], 50) == 1.0
    assert percentile([2, 1], 50.1) == 2.0
    assert percentile([2, 1], 100) == 2.0
    assert percentile([3, 1, 2], 99) == 3.0
    assert percentile([3, 1, 2], 66) == 2.0
    assert percentile([3, 1, 2], 67) == 3.0


def test_nothing_measured_is_zero_and_q_is_checked():
    assert percentile([], 99) == 0.0
    assert sorted_percentile([], 50) == 0.0
    assert percentiles([], (50, 99, 100)) == (0.0, 0.0, 0.0)
    for q in (-1, 100.5):
        with pytest.raises(ValueError, match="between 0 and 100"):
            percentile([1.0], q)


def test_several_at_once_and_the_index():
    assert percentiles([5, 1, 4, 2, 3], (0, 50, 80, 81, 100)) == (1.0, 3.0, 4.0, 5.0, 5.0)
    assert [rank_index(4, q) for q in (0, 25, 26, 50, 75, 76, 100)] == [0, 0, 1, 1, 2, 3, 3]
