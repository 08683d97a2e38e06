"""Tests of the compact count storage: narrow columns, coded views, block merging."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from sad_deploy.counts import HOST, ZERO, CellKey, CountAccumulator, CountTable, OpCounts
from sad_deploy.counts.columns import Columns, group_sums, narrow
from sad_deploy.errors import ExecutionError

FIELDS = ("ac", "spikes", "packets", "hops_ew", "neuron_updates_active")


def test_narrow_picks_the_smallest_unsigned_type() -> None:
    assert narrow(np.array([0, 255])).dtype == np.uint8
    assert narrow(np.array([256])).dtype == np.uint16
    assert narrow(np.array([2**32 - 1])).dtype == np.uint32
    assert narrow(np.array([2**32])).dtype == np.int64
    assert narrow(np.zeros(0, np.int64)).dtype == np.uint8


def test_columns_drop_zero_fields_but_keep_records() -> None:
    cols = Columns.of(3, {"ac": np.array([0, 0, 0]), "spikes": np.array([1, 0, 300])})
    assert set(cols.fields) == {"spikes"} and cols.n == 3
    assert list(cols.records()) == [OpCounts(spikes=1), ZERO, OpCounts(spikes=300)]
    assert cols.total() == OpCounts(spikes=301)
    with pytest.raises(ExecutionError, match="has 2 values, not 3"):
        Columns.of(3, {"ac": np.array([1, 2])})


def test_group_sums_are_exact_beyond_float64() -> None:
    big = 2**60  # bincount's float64 would round; the int64 path must not
    cols = Columns.of(3, {"ac": np.array([big, 1, 3], dtype=np.int64)})
    sums = group_sums(np.array([0, 0, 1]), 2, cols)
    assert sums.row(0) == OpCounts(ac=big + 1) and sums.row(1) == OpCounts(ac=3)
    gap = group_sums(np.array([0, 0, 2]), 3, cols)  # group 1 has no record
    assert [gap.row(i).ac for i in range(3)] == [big + 1, 0, 3]


def _random_run(seed: int) -> tuple[CountAccumulator, dict[CellKey, OpCounts]]:
    """Blocks and single cells with repeated keys, and the naive dict sum of the same cells."""
    rng = np.random.default_rng(seed)
    acc = CountAccumulator()
    naive: defaultdict[CellKey, OpCounts] = defaultdict(lambda: ZERO)
    for _ in range(30):
        node = f"n{int(rng.integers(0, 6))}"
        size = int(rng.integers(0, 40))
        cores, steps = rng.integers(-1, 9, size), rng.integers(0, 5, size)
        given = rng.choice(FIELDS, size=int(rng.integers(1, 4)), replace=False).tolist()
        values = {f: rng.integers(0, 70000, size) * int(rng.integers(0, 2)) for f in given}
        acc.add_block(node, cores, steps, **values)
        for i in range(size):
            key = (node, None if cores[i] < 0 else int(cores[i]), int(steps[i]))
            naive[key] = naive[key] + OpCounts(**{f: int(v[i]) for f, v in values.items()})
        if rng.random() < 0.3:
            key = (node, HOST, int(rng.integers(0, 5)))
            acc.add(*key, OpCounts(host_flops=7))
            naive[key] = naive[key] + OpCounts(host_flops=7)
    return acc, dict(naive)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_accumulated_blocks_equal_the_naive_sums(seed: int) -> None:
    acc, naive = _random_run(seed)
    table = acc.freeze()
    reference = CountTable.from_cells(naive.items())
    assert dict(table.cells.items()) == naive
    for view in ("by_node", "by_core", "by_step", "by_core_step"):
        got, want = getattr(table, view), getattr(reference, view)
        assert list(got) == list(want) and dict(got.items()) == dict(want.items()), view
    assert table.total == sum(naive.values(), ZERO)
    assert dict(table.per_core_steps().items()) == dict(reference.per_core_steps().items())


def test_views_look_keys_up_and_refuse_unknown_ones() -> None:
    acc, naive = _random_run(3)
    table = acc.freeze()
    key = next(iter(naive))
    assert key in table.cells and table.cells[key] == naive[key]
    assert ("nope", 0, 0) not in table.cells and table.cells.get(("n0", 0, 99)) is None
    assert table.by_core.get(10**9) is None and "x" not in table.by_step
    with pytest.raises(KeyError):
        table.by_core_step[(0, -1)]


def test_freeze_again_and_after_more_counts() -> None:
    acc, _ = _random_run(4)
    first = acc.freeze()
    assert dict(acc.freeze().cells.items()) == dict(first.cells.items())
    acc.add_block("late", np.array([0, 0]), np.array([1, 1]), ac=np.array([2, 3]))
    again = acc.freeze()
    assert again.cells[("late", 0, 1)] == OpCounts(ac=5)
    assert again.total == first.total + OpCounts(ac=5)


def test_core_steps_arrays_match_the_per_core_rows() -> None:
    acc, _ = _random_run(5)
    table = acc.freeze()
    cells = table.core_steps()
    rows = table.per_core_steps()
    assert cells.cores.tolist() == list(rows)
    for i in range(len(cells.step)):
        core, step = int(cells.cores[cells.core_index[i]]), int(cells.step[i])
        assert cells.cols.row(i) == rows[core][step]


def test_blocks_refuse_unknown_fields_and_negative_counts() -> None:
    acc = CountAccumulator()
    with pytest.raises(ExecutionError, match="unknown count field"):
        acc.add_block("n", np.array([0]), np.array([0]), bogus=np.array([1]))
    with pytest.raises(ExecutionError, match="negative or inconsistent"):
        acc.add_block("n", np.array([0]), np.array([0]), ac=np.array([-1]))
    with pytest.raises(ExecutionError, match="negative or inconsistent"):
        acc.add_block("n", np.array([0]), np.array([0]), mac_effective=np.array([2]))


def test_values_beyond_int64_fall_back_to_exact_python_sums() -> None:
    acc = CountAccumulator()
    acc.add("n", 0, 0, OpCounts(ac=2**62))
    acc.add_block("n", np.array([0]), np.array([0]), ac=np.array([2**62]))
    assert acc.freeze().total == OpCounts(ac=2**63)


def test_numpy_integer_keys_find_their_cells() -> None:
    acc = CountAccumulator()
    acc.add_block("n", np.array([3]), np.array([2]), ac=np.array([4]))
    table = acc.freeze()
    assert table.cells[("n", np.int64(3), np.int32(2))] == OpCounts(ac=4)
    assert table.by_core[np.int64(3)] == table.by_step[np.uint8(2)] == OpCounts(ac=4)
    assert ("n", True, 2) not in table.cells  # a bool is not a core id
