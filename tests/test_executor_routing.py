"""The executor with a placement: per-core counts, packets, hops, against an independent walk."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sad_deploy import latency
from sad_deploy.counts import HOST, ZERO
from sad_deploy.executor import run
from sad_deploy.hwprofile import HardwareProfile, load_profile
from sad_deploy.ir import Graph
from sad_deploy.ir.ops_synapse import SynapseOp
from sad_deploy.partition import Placement, SliceTable, partition
from sad_deploy.partition.check import _SliceWalk, _tile_elements
from tests.test_executor_helpers import split_conv_graph, two_layer_graph
from tests.test_partition_split import small_fanin

SIZE = 32


@pytest.fixture(scope="module")
def graph() -> Graph:
    return two_layer_graph(size=SIZE)


@pytest.fixture(scope="module")
def x() -> torch.Tensor:
    return torch.randn(3, 1, 2, SIZE, SIZE, generator=torch.Generator().manual_seed(0)) * 2


def _slices(placement: Placement) -> list[tuple[SliceTable, int, int]]:
    """(table, tile, input-channel part) of every slice."""
    return [(t, flat, part) for t in placement.slices for flat in range(len(t.cores))
            for part in range(t.parts)]  # fmt: skip


def _pairs(graph: Graph, placement: Placement) -> dict[str, np.ndarray]:
    """Source group -> unique (source element, destination core) rows, walked element-wise."""
    rows: dict[str, list[np.ndarray]] = {}
    placed = {t.group: t for t in placement.slices}
    for table, flat, part in _slices(placement):
        node = graph.node(table.group)
        ranges = {op: (b[part], b[part + 1]) for op, b in table.splits}
        walk = _SliceWalk(graph, placement, table.group, 8, False, (part, ranges))
        walk.value(node.inputs[0], _tile_elements(table, flat, node.meta.shape), False)
        core = table.part_core(flat, part)
        for src, parts in walk.sources.items():
            if src in placed:
                elems = np.unique(np.concatenate(parts))
                rows.setdefault(src, []).append(np.stack([elems, np.full_like(elems, core)], 1))
    return {k: np.unique(np.concatenate(v), axis=0) for k, v in rows.items()}


def _expected(
    graph: Graph, placement: Placement, profile: HardwareProfile, spikes: dict[str, torch.Tensor]
) -> dict[str, int]:
    pos = placement.positions
    xyz = {int(c): pos.of(int(c)) for c in pos.core}
    tables = {t.group: t for t in placement.slices}
    out = {"packets": 0, "hops": 0, "intra": 0}
    for src, rows in _pairs(graph, placement).items():
        fired = spikes[src].reshape(spikes[src].shape[0], -1).sum(0).numpy()
        shape = graph.meta(src).shape
        table = tables[src]
        for elem, dst in rows.tolist():
            n = int(fired[elem])
            if not n:
                continue
            idx = np.unravel_index(elem, shape)
            tile = [i // t for i, t in zip(idx, table.tile, strict=False)]
            g = table.grid
            src_core = int(
                table.cores[((tile[0] * g[1] + tile[1]) * g[2] + tile[2]) * g[3] + tile[3]]
            )
            (ca, la, pa), (cb, lb, pb) = xyz[src_core], xyz[dst]
            same_tile = ca == cb and profile.core_tile(la) == profile.core_tile(lb)
            out["packets"] += n
            out["intra"] += n * same_tile
            out["hops"] += 0 if same_tile else n * (abs(pa[0] - pb[0]) + abs(pa[1] - pb[1]))
    return out


@pytest.mark.parametrize("name", ["spinnaker2", "truenorth", "loihi1"])
def test_packets_and_hops_equal_an_element_wise_walk(
    graph: Graph, x: torch.Tensor, name: str
) -> None:
    profile = load_profile(name)
    placement = partition(graph, profile)
    result = run(graph, {"x": x}, placement, record="all")
    spikes = {k[1:]: v for k, v in result.outputs.items() if k.startswith("%")}
    want = _expected(graph, placement, profile, spikes)
    total = result.total
    assert total.packets == want["packets"] > 0
    assert total.intra_tile_packets == want["intra"]
    assert total.hops_ew + total.hops_ns == want["hops"]
    assert total.packets == total.packets_in


def test_split_layers_receive_spikes_on_the_part_of_their_channel() -> None:
    graph = split_conv_graph()
    profile = small_fanin("loihi2-kapoho-point")
    placement = partition(graph, profile)
    assert placement.table("lif1").parts > 1
    gen = torch.Generator().manual_seed(1)
    inputs = {i.name: torch.randn((3, *i.meta.shape), generator=gen) * 2 for i in graph.inputs}
    result = run(graph, inputs, placement, record="all", profile=profile)
    spikes = {k[1:]: v for k, v in result.outputs.items() if k.startswith("%")}
    want = _expected(graph, placement, profile, spikes)
    sent = sum((c for n, c in result.per_node.items()
                if not isinstance(graph.node(n).op, SynapseOp)), ZERO)  # fmt: skip
    assert sent.packets == want["packets"] > 0 and sent.partial_sum_packets == 0
    assert sent.intra_tile_packets == want["intra"]
    assert sent.hops_ew + sent.hops_ns == want["hops"]
    assert result.total.packets == result.total.packets_in


def test_backends_agree_per_cell_with_a_placement(graph: Graph, x: torch.Tensor) -> None:
    placement = partition(graph, load_profile("spinnaker2"))
    dense = run(graph, {"x": x}, placement)
    event = run(graph, {"x": x}, placement, backend="event")
    assert dense.counts.cells == event.counts.cells
    assert len([c for c in dense.per_core if c is not HOST]) == placement.cores_used


def test_placement_keeps_totals_and_feeds_latency(graph: Graph, x: torch.Tensor) -> None:
    profile = load_profile("loihi2")
    placement = partition(graph, profile)
    placed = run(graph, {"x": x}, placement)
    alone = run(graph, {"x": x})
    for field in ("ac", "mac_dense", "mac_effective", "spikes", "neuron_updates_active"):
        assert getattr(placed.total, field) == getattr(alone.total, field), field
    assert alone.total.packets == 0 and placed.total.packets > 0
    report = latency.estimate(placed.per_core_steps, profile, chips_used=placement.chips_used)
    assert report.total_s > 0 and len(report.steps) == placed.n_steps


def test_host_groups_send_bytes_not_packets(graph: Graph, x: torch.Tensor) -> None:
    placement = partition(graph, load_profile("loihi1"))  # binary spikes: lif1 on the host
    assert "lif1" in placement.host_groups
    result = run(graph, {"x": x}, placement, record=("lif1",))
    assert result.per_node["lif1"].packets == 0
    spikes = int(result.outputs["%lif1"].sum())
    assert result.per_core[HOST].host_bytes_in == 4 * spikes  # address events into the cores


@pytest.mark.parametrize(("n", "high"), [(0, 5), (1, 1), (200, 50), (300, 10**7), (10**5, 10**5)])
def test_unique_inverse_equals_numpy_unique(n: int, high: int) -> None:
    from sad_deploy.executor.routing import unique_inverse

    a = np.random.default_rng(n).integers(0, high, n)
    keys, inverse = unique_inverse(a)
    want_keys, want_inverse = np.unique(a, return_inverse=True)
    assert np.array_equal(keys, want_keys)
    assert np.array_equal(inverse, want_inverse.reshape(-1))
    assert np.array_equal(keys[inverse], a)
