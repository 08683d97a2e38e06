"""Layers split by input channel: synaptic events per part core, spikes to the part holding
their channel and partial-sum packets to the soma, against counts taken independently from the
recorded spike tensors (masked convolutions of the binarised inputs and weights)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sad_deploy import energy, latency
from sad_deploy.counts import ZERO, OpCounts
from sad_deploy.executor import BACKENDS, Backend, run
from sad_deploy.hwprofile import HardwareProfile, load_profile
from sad_deploy.ir import LIF, Conv2d, Graph, GraphBuilder, Linear, TensorMeta
from sad_deploy.ir.ops_synapse import SynapseOp
from sad_deploy.partition import Placement, SliceTable, partition
from sad_deploy.partition.check import check_placement
from sad_deploy.partition.placement import CorePositions
from sad_deploy.quantize import quantize_graph, run_quantized
from tests.test_executor_helpers import dyadic, split_conv_graph
from tests.test_partition_split import small_fanin

STEPS = 3
#: kind -> (input channels, channel bounds of the two parts inside the op's channel group)
KINDS = {
    "conv": (8, (0, 4, 8)),
    "grouped": (8, (0, 1, 4)),  # groups=2: part 1 holds channels 1-3 and 5-7
    "linear": (16, (0, 5, 16)),
    "real": (8, (0, 3, 8)),  # real input: effective and dense MACs
}


def _graph(kind: str) -> Graph:
    """x -> [LIF ->] one synapse op -> LIF; the op's input is real only for ``real``."""
    rng = np.random.default_rng(4)
    cin = KINDS[kind][0]
    b = GraphBuilder()
    if kind == "linear":
        x = b.input("x", TensorMeta((1, cin), "float32", "real", STEPS))
        b.param("w", dyadic(rng, 6, cin, scale=4))
        op: SynapseOp = Linear(weight="w")
    else:
        x = b.input("x", TensorMeta((1, cin, 6, 6), "float32", "real", STEPS))
        groups = 2 if kind == "grouped" else 1
        b.param("w", dyadic(rng, 4, cin // groups, 3, 3, scale=4))
        op = Conv2d(weight="w", padding=(1, 1), groups=groups)
    src = x if kind == "real" else b.add("lif0", LIF(), [x])
    b.output("out", b.add("lif1", LIF(), [b.add("syn", op, [src])]))
    return b.build()


def _split(placement: Placement, profile: HardwareProfile, bounds: tuple[int, ...]) -> Placement:
    """The placement with lif1's one tile split in two parts, part 1 on a far free core."""
    table = placement.table("lif1")
    assert len(table.cores) == 1
    pos = placement.positions
    assert pos.chip.max() == 0
    core = int(max(set(range(int(profile.cores_per_chip or 0))) - set(pos.core.tolist())))
    split = SliceTable(table.group, table.view, table.tile, table.grid, table.cores, 2,
                       np.array([[core]]), (("syn", bounds),))  # fmt: skip
    x, y = profile.core_xy(core)
    order = np.argsort(np.append(pos.core, core))
    positions = CorePositions(
        np.append(pos.core, core)[order],
        np.append(pos.chip, 0)[order],
        np.append(pos.local, core)[order],
        np.concatenate([pos.xyz, [[x, y, 0]]])[order],
    )
    slices = tuple(split if t.group == "lif1" else t for t in placement.slices)
    return replace(placement, slices=slices, positions=positions)


def _part_hits(op: SynapseOp, weight: np.ndarray, x: torch.Tensor, lo: int, hi: int
               ) -> torch.Tensor:  # fmt: skip
    """Events from the input channels with offset in [lo, hi) (inside the op's channel group)
    reaching each output, all steps of x (T, N, ...): the other channels masked to zero."""
    assert isinstance(op, Conv2d | Linear)
    w = torch.as_tensor(weight) != 0
    per = w.shape[1]
    offset = torch.arange(x.shape[2]) % per
    held = (offset >= lo) & (offset < hi)
    nz = ((x != 0) & held.view([1, 1, -1] + [1] * (x.dim() - 3))).double().flatten(0, 1)
    keep = (torch.arange(per) >= lo) & (torch.arange(per) < hi)
    mask = (w & keep.view([1, -1] + [1] * (w.dim() - 2))).double()
    if isinstance(op, Linear):
        return F.linear(nz, mask)
    return F.conv2d(nz, mask, None, op.stride, op.padding, op.dilation, op.groups)


def _hits(graph: Graph, op_name: str, x: torch.Tensor, lo: int, hi: int) -> torch.Tensor:
    op = graph.node(op_name).op
    return _part_hits(op, np.asarray(graph.params[op.weight]), x, lo, hi)  # type: ignore[attr-defined]


def _by_node_core(cells: dict) -> dict[tuple[str, int | None], OpCounts]:
    out: dict[tuple[str, int | None], OpCounts] = defaultdict(lambda: ZERO)
    for (node, core, _), c in cells.items():
        out[(node, core)] = out[(node, core)] + c
    return out


def _case(kind: str) -> tuple[Graph, Placement, HardwareProfile, dict[str, torch.Tensor]]:
    graph = _graph(kind)
    profile = load_profile("loihi2")
    placement = _split(partition(graph, profile), profile, KINDS[kind][1])
    gen = torch.Generator().manual_seed(7)
    shape = (STEPS, *graph.inputs[0].meta.shape)
    rate = 0.3 if kind == "linear" else 0.08  # sparse: some neurons get no event from a part
    driven = torch.rand(shape, generator=gen) < rate
    return graph, placement, profile, {"x": driven * (2.0 + torch.rand(shape, generator=gen))}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_split_counts_per_part_core_equal_the_recorded_spikes(kind: str, backend: Backend) -> None:
    graph, placement, profile, inputs = _case(kind)
    violations = check_placement(graph, placement, profile).violations
    # The hand-made split is a valid mapping, except that 8-bit graded (real) inputs would
    # need wider partial sums than loihi2 carries: irrelevant to what is counted here.
    assert all("partial sums need" in v for v in violations) and (kind == "real" or not violations)
    table = placement.table("lif1")
    soma, part = int(table.cores[0]), int(table.part_cores[0, 0])
    result = run(graph, inputs, placement, backend, record="all", profile=profile)
    x = inputs["x"] if kind == "real" else result.outputs["%lif0"]
    lo, mid, hi = KINDS[kind][1]
    hits = [_hits(graph, "syn", x, lo, mid), _hits(graph, "syn", x, mid, hi)]
    got = _by_node_core(dict(result.counts.cells))
    field = "mac_effective" if kind == "real" else "ac"
    for core, h in zip((soma, part), hits, strict=True):
        assert getattr(got[("syn", core)], field) == int(h.sum()) > 0
    if kind == "real":  # dense MACs: every output x the part's channels x taps
        outputs = STEPS * graph.meta("syn").numel
        assert got[("syn", soma)].mac_dense == outputs * (mid - lo) * 9
        assert got[("syn", part)].mac_dense == outputs * (hi - mid) * 9
    # One partial sum per (neuron, step) that got an event from part 1, part core -> soma.
    sent = int((hits[1] > 0).sum())
    assert 0 < sent < STEPS * graph.meta("syn").numel  # some neurons got none: not sent
    psum = got[("syn", part)]
    assert psum.partial_sum_packets == psum.packets == sent
    assert got[("syn", soma)].packets_in == sent
    (_, _, a), (_, _, b) = placement.positions.of(part), placement.positions.of(soma)
    assert (psum.hops_ew, psum.hops_ns) == (sent * abs(a[0] - b[0]), sent * abs(a[1] - b[1]))
    assert psum.hops_ew + psum.hops_ns > 0
    # The node's totals do not depend on the split.
    alone = run(graph, inputs, backend=backend).per_node["syn"]
    placed = result.per_node["syn"]
    assert (placed.ac, placed.mac_dense, placed.mac_effective) == (
        alone.ac, alone.mac_dense, alone.mac_effective)  # fmt: skip
    if kind != "real":  # each lif0 spike reaches exactly the part holding its channel
        s = result.outputs["%lif0"] != 0
        offset = torch.arange(s.shape[2]) % hi  # hi: the channels of one channel group
        in_part = [int(s[:, :, (offset >= a0) & (offset < a1)].sum())
                   for a0, a1 in ((lo, mid), (mid, hi))]  # fmt: skip
        assert [got[("lif0", c)].packets_in for c in (soma, part)] == in_part
        assert result.per_node["lif0"].packets == int(s.sum())


@pytest.fixture(scope="module")
def partitioned() -> tuple[Graph, Placement, HardwareProfile, dict[str, torch.Tensor]]:
    graph = split_conv_graph()
    profile = small_fanin("loihi2-kapoho-point")
    placement = partition(graph, profile)
    gen = torch.Generator().manual_seed(3)
    inputs = {i.name: torch.randn((STEPS, *i.meta.shape), generator=gen) * 2 for i in graph.inputs}
    return graph, placement, profile, inputs


def _tile_reference(
    graph: Graph, table: SliceTable, values: dict[str, torch.Tensor]
) -> tuple[dict[int, int], dict[int, int]]:
    """Per core: synaptic events and partial sums sent, tile by tile from tile boxes."""
    events: dict[int, int] = defaultdict(int)
    sent: dict[int, int] = defaultdict(int)
    for flat in range(len(table.cores)):
        box = (slice(None), *(slice(lo, hi) for lo, hi in table.tile_box(flat)))
        for k in range(table.parts):
            core = table.part_core(flat, k)
            written = torch.zeros(())
            for op_name, bounds in table.splits:
                x = values[graph.node(op_name).inputs[0]]
                h = _hits(graph, op_name, x, bounds[k], bounds[k + 1])
                h = h.reshape(STEPS, *graph.meta(op_name).shape)[box]
                events[core] += int(h.sum())
                written = (h > 0) | (written > 0)
            if k and core != table.cores[flat]:
                sent[core] += int(written.sum())
    return events, sent


def test_partitioned_split_equals_a_per_tile_reference(
    partitioned: tuple[Graph, Placement, HardwareProfile, dict[str, torch.Tensor]],
) -> None:
    graph, placement, profile, inputs = partitioned
    table = placement.table("lif1")
    assert table.parts >= 3 and {op for op, _ in table.splits} == {"conv", "cut"}
    result = run(graph, inputs, placement, record="all", profile=profile)
    values = {k[1:]: v for k, v in result.outputs.items() if k.startswith("%")}
    events, sent = _tile_reference(graph, table, values)
    got = _by_node_core(dict(result.counts.cells))
    for core, n in events.items():
        assert got[("conv", core)].ac + got[("cut", core)].ac == n, core
    # conv and cut reach the same neurons (an Add): one packet per neuron, under the last op.
    assert sum(sent.values()) > 0
    assert {c: got[("cut", c)].partial_sum_packets for c in sent} == sent
    assert result.per_node["conv"].partial_sum_packets == 0
    # At most one packet per (neuron, part, step): within the partitioner's rate-1 estimate.
    per_step = result.total.partial_sum_packets / STEPS
    assert per_step <= placement.traffic.partial_sum_packets
    total = result.total
    assert total.packets == total.packets_in
    alone = run(graph, inputs).total
    assert (total.ac, total.spikes) == (alone.ac, alone.spikes)


def test_backends_agree_on_every_cell_of_split_placements(
    partitioned: tuple[Graph, Placement, HardwareProfile, dict[str, torch.Tensor]],
) -> None:
    cases = [_case(k) for k in sorted(KINDS)] + [partitioned]
    for graph, placement, profile, inputs in cases:
        dense = run(graph, inputs, placement, "dense", profile=profile)
        event = run(graph, inputs, placement, "event", profile=profile)
        assert dense.counts.cells == event.counts.cells
        assert all(torch.equal(dense.outputs[k], event.outputs[k]) for k in dense.outputs)
        assert dense.total.partial_sum_packets > 0


def test_partial_sums_reach_energy_and_latency_as_packets() -> None:
    graph, placement, profile, inputs = _case("conv")
    result = run(graph, inputs, placement, profile=profile)
    psum = result.per_node["syn"]
    rest = sum((c for n, c in result.per_node.items() if n != "syn"), ZERO)
    assert psum.packets == psum.packets_in == result.total.partial_sum_packets > 0

    def routing(c: OpCounts) -> float:
        return energy.estimate(c, profile, unknown="exclude").breakdown_mj["routing"]

    # Charged once, through their packets and hops; the subset field itself costs nothing.
    assert routing(result.total) == pytest.approx(routing(psum) + routing(rest))
    assert routing(psum) > 0
    assert routing(OpCounts(partial_sum_packets=psum.partial_sum_packets)) == 0
    # Sent == received holds with the partial sums (the model checks it); they add network time.
    report = latency.estimate_steps(result.per_core_steps, profile, unknown="exclude")
    assert report.breakdown_s["network"] > 0 and report.total_s > 0


def test_integer_split_run_equals_the_reference_in_both_backends() -> None:
    graph = split_conv_graph()
    profile = small_fanin("loihi2-kapoho-point")
    gen = torch.Generator().manual_seed(5)
    inputs = {i.name: torch.randn((STEPS, *i.meta.shape), generator=gen) * 2 for i in graph.inputs}
    qgraph = quantize_graph(graph, profile, [inputs])
    placement = partition(qgraph.graph, profile)
    assert placement.table("lif1").parts > 1
    ref = run_quantized(qgraph, inputs)
    dense, event = (run(qgraph, inputs, placement, b, profile=profile) for b in BACKENDS)
    assert all(torch.equal(dense.outputs[k], v) for k, v in ref.outputs.items())
    assert dense.counts.cells == event.counts.cells
    assert dense.total.partial_sum_packets > 0
    assert dense.total.ac == run(qgraph, inputs).total.ac
