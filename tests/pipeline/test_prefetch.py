"""The offline passes' read-ahead (fusion.frames.prefetched): order, bounded look-ahead, errors."""

from __future__ import annotations

import threading

import pytest

from fusion.frames import prefetched


def test_rows_come_in_order_computed_in_another_thread_at_most_ahead_rows_early() -> None:
    asked: list[int] = []
    threads: set[str] = set()

    def fn(i: int) -> int:
        asked.append(i)
        threads.add(threading.current_thread().name)
        return i * i

    got = []
    for k, v in enumerate(prefetched(fn, 10, ahead=2)):
        got.append(v)
        assert max(asked) <= k + 2  # never more than `ahead` rows before the one handed out
    assert got == [i * i for i in range(10)]
    assert threads and threading.current_thread().name not in threads


def test_an_error_is_raised_at_its_row() -> None:
    def fn(i: int) -> int:
        if i == 3:
            raise ValueError("row 3 is bad")
        return i

    it = prefetched(fn, 6)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    with pytest.raises(ValueError, match="row 3"):
        next(it)


def test_no_rows() -> None:
    assert list(prefetched(lambda i: i, 0)) == []


def test_then_sees_the_rows_in_order_on_one_thread_of_its_own() -> None:
    """``then`` keeps state from row to row (the horizon's track): it must see every row once, in
    order, on one thread, whatever order the readers finish in."""
    import time

    seen: list[int] = []
    threads: set[str] = set()

    def fn(i: int) -> int:
        time.sleep(0.002 * ((7 * i) % 3))  # rows finish out of order
        return i

    def then(i: int) -> tuple[int, int]:
        threads.add(threading.current_thread().name)
        seen.append(i)
        return i, len(seen)

    got = list(prefetched(fn, 12, ahead=4, workers=3, then=(then,)))
    assert got == [(i, i + 1) for i in range(12)] and seen == list(range(12))
    assert len(threads) == 1 and threading.current_thread().name not in threads


def test_an_error_in_then_is_raised_at_its_row() -> None:
    def then(i: int) -> int:
        if i == 2:
            raise ValueError("then failed on row 2")
        return -i

    it = prefetched(lambda i: i, 5, then=(then,))
    assert [next(it) for _ in range(2)] == [0, -1]
    with pytest.raises(ValueError, match="row 2"):
        next(it)


def test_stages_chain_in_order_each_on_its_own_thread() -> None:
    """Pass 1's shape: two stateful stages after the reader, g2(g1(fn(i))), each seeing every row in
    order on a thread of its own."""
    seen: dict[str, list[int]] = {"g1": [], "g2": []}
    names: dict[str, set[str]] = {"g1": set(), "g2": set()}

    def stage(key: str, add: int):  # noqa: ANN202
        def g(v: int) -> int:
            names[key].add(threading.current_thread().name)
            seen[key].append(v)
            return v + add
        return g

    got = list(prefetched(lambda i: 10 * i, 8, ahead=3, then=(stage("g1", 1), stage("g2", 100))))
    assert got == [10 * i + 101 for i in range(8)]
    assert seen["g1"] == [10 * i for i in range(8)] and seen["g2"] == [10 * i + 1 for i in range(8)]
    assert len(names["g1"]) == len(names["g2"]) == 1 and names["g1"] != names["g2"]
