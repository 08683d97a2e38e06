"""Input-channel splitting and exact (dilated) fan-out: fits checked by the independent checker."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sad_deploy.errors import PartitionError
from sad_deploy.hwprofile import HardwareProfile, Quantity, load_profile
from sad_deploy.ir import LIF, Add, BatchNorm, Concat, Conv2d, Graph, GraphBuilder, TensorMeta
from sad_deploy.partition import Placement, partition
from sad_deploy.partition.check import check_placement
from sad_deploy.partition.reads import part_bounds


def with_core(profile: HardwareProfile, **limits: float | bool) -> HardwareProfile:
    """A copy of ``profile`` with core limits replaced (numbers become quantities)."""
    update = {k: (v if isinstance(v, bool) else Quantity(v=v)) for k, v in limits.items()}
    return profile.model_copy(update={"core": profile.core.model_copy(update=update)})


def wide_conv_graph(cin: int = 16, residual: bool = True) -> Graph:
    """LIF -> 3x3 conv cin->4, + a 1x1 side conv and a real host residual -> LIF.

    Fan-in per neuron: cin * 9 + cin + 1; as in SAD's encoder head, the real residual is a
    direct (synapse-free) host input that stays on the soma part.
    """
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, cin, 6, 6), "float32", "spike", steps=2))
    s0 = b.add("lif0", LIF(), [x])
    w = b.param("w", np.ones((4, cin, 3, 3), np.float32))
    h = b.add("conv", Conv2d(weight=w, padding=(1, 1)), [s0])
    if residual:
        side = b.add("lif_side", LIF(), [x])
        w1 = b.param("w1", np.ones((4, cin, 1, 1), np.float32))
        h = b.add("add", Add(), [h, b.add("cut", Conv2d(weight=w1), [side])])
        real = b.input("r", TensorMeta((1, 4, 6, 6), "float32", "real", steps=2))
        h = b.add("add_real", Add(), [h, real])
    b.output("out", b.add("lif1", LIF(), [h]))
    return b.build()


def small_fanin(name: str, fanin: int = 60) -> HardwareProfile:
    return with_core(load_profile(name), max_fanin_axons=fanin, max_neurons=64)


@pytest.mark.parametrize("strategy", ["optimized", "sequential"])
def test_split_fits_what_one_core_cannot(strategy: str) -> None:
    graph = wide_conv_graph()
    profile = small_fanin("loihi2")
    placement = partition(graph, profile, strategy=strategy)
    table = placement.table("lif1")
    assert table.parts >= 3  # 16 * 9 + 16 + 1 axons need at least 3 parts of <= 60
    assert table.part_cores.shape == (len(table.cores), table.parts - 1)
    assert dict(table.splits)["conv"] == part_bounds(16, table.parts)
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]
    assert max(u["fanin"] for u in report.usage.values()) <= 60
    # each partial part sends one graded packet per neuron and step to its soma core
    n_neurons = 4 * 6 * 6
    assert placement.traffic.partial_sum_packets == pytest.approx(
        (table.parts - 1) * n_neurons, rel=0.01
    )
    assert placement.traffic.packets >= placement.traffic.partial_sum_packets
    assert any("input-channel split" in n for n in placement.notes)


def test_split_costs_cores_and_packets() -> None:
    graph = wide_conv_graph(residual=False)
    roomy = with_core(load_profile("loihi2"), max_fanin_axons=4096, max_neurons=64)
    tight = small_fanin("loihi2")
    a, b = partition(graph, roomy), partition(graph, tight)
    assert b.cores_used > a.cores_used
    assert b.traffic.packets > a.traffic.packets


def test_checker_rejects_a_split_dropped_or_broken() -> None:
    graph = wide_conv_graph()
    profile = small_fanin("loihi2")
    placement = partition(graph, profile)
    table = placement.table("lif1")
    whole = replace(table, parts=1, part_cores=np.zeros((0, 0), np.int64), splits=())
    broken = replace(table, splits=(("conv", (0, 3, 15)),))
    for bad_table in (whole, broken):
        slices = tuple(bad_table if t.group == "lif1" else t for t in placement.slices)
        bad = replace(placement, slices=slices)
        assert not check_placement(graph, bad, profile).ok


def test_no_graded_spikes_no_split() -> None:
    graph = wide_conv_graph(residual=False)
    with pytest.raises(PartitionError, match=r"needs 144 fan-in axons .* needs graded spikes"):
        partition(graph, small_fanin("loihi1"))
    placement = partition(graph, small_fanin("loihi2"))
    report = check_placement(graph, placement, small_fanin("loihi1"))
    assert any("without graded spikes" in v for v in report.violations)


def test_split_round_trips_through_json(tmp_path: Path) -> None:
    graph = wide_conv_graph()
    placement = partition(graph, small_fanin("loihi2"))
    placement.save(tmp_path / "p.json")
    loaded = Placement.load(tmp_path / "p.json")
    assert loaded == placement
    assert loaded.table("lif1").parts == placement.table("lif1").parts > 1
    assert check_placement(graph, loaded, small_fanin("loihi2")).ok


def dilated_graph(dilation: int) -> Graph:
    """A spike source read by a dilated 3x3 conv: hull (2d+1)^2 positions, 9 real taps."""
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, 24, 24), "float32", "spike", steps=1))
    s0 = b.add("src", LIF(), [x])
    w = b.param("w", np.ones((8, 2, 3, 3), np.float32))
    conv = Conv2d(weight=w, padding=(dilation, dilation), dilation=(dilation, dilation))
    b.output("out", b.add("dst", LIF(), [b.add("conv", conv, [s0])]))
    return b.build()


@pytest.mark.parametrize("strategy", ["optimized", "sequential"])
def test_dilated_fanout_is_exact(strategy: str) -> None:
    # one destination neuron per core: a source neuron reaches 8 channels x 9 taps = 72
    # slices at most; the kernel hull (13 x 13 positions) would claim 8 x 169 = 1,352
    graph = dilated_graph(6)
    profile = with_core(load_profile("loihi2"), max_neurons=1, max_fanout_edges=80)
    placement = partition(graph, profile, strategy=strategy, chips=64)
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]
    src_core = int(placement.table("src").cores[0])
    assert report.usage[src_core]["fanout"] <= 72


def test_dilated_traffic_counts_only_real_taps() -> None:
    profile = with_core(load_profile("loihi2"), max_neurons=1)
    small = partition(dilated_graph(1), profile, strategy="sequential", chips=64)
    wide = partition(dilated_graph(6), profile, strategy="sequential", chips=64)
    # with dilation 6 more taps fall off the 24 x 24 border, never more pairs than 9 taps
    assert wide.traffic.packets <= small.traffic.packets * 1.0001


# ---- property: random graphs that need input splitting --------------------------------------


@st.composite
def wide_graphs(draw: st.DrawFn) -> Graph:
    """Conv chains with many input channels, optional residual adds, concats and dilation."""
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    b = GraphBuilder()
    hw = draw(st.integers(3, 7))
    x = b.input("x", TensorMeta((1, draw(st.integers(4, 12)), hw, hw), "float32", "spike", 2))
    spikes = [b.add("lif_in", LIF(), [x])]
    for i in range(draw(st.integers(1, 3))):
        k = draw(st.sampled_from([1, 3]))
        dil = draw(st.sampled_from([1, 2])) if k == 3 else 1
        src = spikes[-1]
        if (
            len(spikes) > 1
            and b.meta(spikes[-2]).shape == b.meta(src).shape
            and draw(st.booleans())
        ):
            src = b.add(f"cat{i}", Concat(axis=1), [spikes[-2], src])
        cin, cout = b.meta(src).shape[1], draw(st.integers(1, 12))
        w = b.param(f"w{i}", rng.standard_normal((cout, cin, k, k)).astype(np.float32))
        conv = Conv2d(weight=w, padding=(dil * (k // 2),) * 2, dilation=(dil, dil))
        h = b.add(f"conv{i}", conv, [src])
        mean, var = (
            b.param(f"m{i}", np.zeros(cout, np.float32)),
            b.param(f"v{i}", np.ones(cout, np.float32)),
        )
        h = b.add(f"bn{i}", BatchNorm(running_mean=mean, running_var=var), [h])
        if b.meta(spikes[-1]).shape == b.meta(h).shape and draw(st.booleans()):
            h = b.add(f"add{i}", Add(), [h, spikes[-1]])  # a direct (synapse-free) input
        spikes.append(b.add(f"lif{i}", LIF(), [h]))
    b.output("out", spikes[-1])
    return b.build()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    wide_graphs(),
    st.integers(12, 60),
    st.integers(2, 32),
    st.booleans(),
    st.sampled_from(["optimized", "sequential"]),
)
def test_property_split_placements_are_valid(
    graph: Graph, fanin: int, neurons: int, sharing: bool, strategy: str
) -> None:
    profile = with_core(
        load_profile("loihi2"),
        max_neurons=neurons,
        max_fanin_axons=fanin,
        max_fanout_edges=2_000,
        synapse_mem_bits=200_000,
        conv_weight_sharing=sharing,
    )
    try:
        placement = partition(graph, profile, strategy=strategy, chips=256)
    except PartitionError as err:
        assert "needs" in str(err)
        return
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]
    for t in placement.slices:  # one soma core per tile, one core per further part
        assert len(t.cores) == int(np.prod(t.grid))
        assert t.part_cores.size == (t.parts - 1) * len(t.cores)
    # the checker's recount: every neuron once, plus one accumulator per neuron and part
    held = sum(u["neurons"] for u in report.usage.values())
    assert held == sum(int(np.prod(t.view)) * t.parts for t in placement.slices)


def test_sequential_fill_falls_back_where_its_fine_slices_starve_a_producer() -> None:
    # 1 x 1 x 1 x 8 runs of a 16-wide, 32-channel consumer: a producer neuron reaches 32
    # channels x 3 rows x up to 2 runs = 192 slices, more than 100 fan-out edges; channel
    # tiles (optimized) need 36
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 4, 8, 16), "float32", "spike", steps=1))
    src = b.add("src", LIF(), [x])
    w = b.param("w", np.ones((32, 4, 3, 3), np.float32))
    b.output("out", b.add("dst", LIF(), [b.add("conv", Conv2d(weight=w, padding=(1, 1)), [src])]))
    graph = b.build()
    profile = with_core(load_profile("loihi2"), max_neurons=8, max_fanout_edges=100)
    placement = partition(graph, profile, strategy="sequential", chips=64)
    assert check_placement(graph, placement, profile).ok
    assert any("tiled as optimized" in n for n in placement.notes)
    assert placement.table("dst").tile != (1, 1, 1, 8)
    with pytest.raises(PartitionError, match="fan-out edges"):  # nothing fits 20 edges
        partition(graph, with_core(profile, max_fanout_edges=20), strategy="sequential")
