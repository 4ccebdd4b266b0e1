"""The offline passes' read-ahead (fusion.pipeline._prefetched): order, bounded look-ahead, errors."""

from __future__ import annotations

import threading

import pytest

from fusion.pipeline import _prefetched


def test_rows_come_in_order_computed_in_another_thread_at_most_ahead_rows_early() -> None:
    asked: list[int] = []
    threads: set[str] = set()

    def fn(i: int) -> int:
        asked.append(i)
        threads.add(threading.current_thread().name)
        return i * i

    got = []
    for k, v in enumerate(_prefetched(fn, 10, ahead=2)):
        got.append(v)
        assert max(asked) <= k + 2  # never more than `ahead` rows before the one handed out
    assert got == [i * i for i in range(10)]
    assert threads and threading.current_thread().name not in threads


def test_an_error_is_raised_at_its_row() -> None:
    def fn(i: int) -> int:
        if i == 3:
            raise ValueError("row 3 is bad")
        return i

    it = _prefetched(fn, 6)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    with pytest.raises(ValueError, match="row 3"):
        next(it)


def test_no_rows() -> None:
    assert list(_prefetched(lambda i: i, 0)) == []
