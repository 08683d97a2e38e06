"""Complementary core sharing and partial-sum widths, checked by the independent checker."""

from __future__ import annotations

import numpy as np
import pytest

from sad_deploy.errors import PartitionError
from sad_deploy.hwprofile import HardwareProfile, Quantity, load_profile
from sad_deploy.ir import LIF, Conv2d, Graph, GraphBuilder, TensorMeta
from sad_deploy.partition import SliceTable, partition
from sad_deploy.partition.check import check_placement
from sad_deploy.partition.synthetic import sad_shaped_graph
from tests.test_partition_split import small_fanin, wide_conv_graph, with_core


def starved_producer_graph() -> Graph:
    """Spikes -> LIF a -> 3x3 conv 8->16 -> LIF b: b is memory-bound with no consumers, and
    its channel tiles use up a's fan-out edges while a's memory stays empty."""
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 8, 8, 8), "float32", "spike", steps=2))
    a = b.add("lif_a", LIF(), [x])
    w = b.param("w", np.ones((16, 8, 3, 3), np.float32))
    h = b.add("conv", Conv2d(weight=w, padding=(1, 1)), [a])
    b.output("out", b.add("lif_b", LIF(), [h]))
    return b.build()


def cores_of(table: SliceTable) -> set[int]:
    """Every core a group's slices use (soma and other parts)."""
    found = set(table.cores.tolist())
    if table.parts > 1:
        found |= set(table.part_cores.ravel().tolist())
    return found


@pytest.mark.parametrize("name", ["loihi1", "loihi2"])
def test_starved_producer_rides_on_memory_bound_cores(name: str) -> None:
    graph = starved_producer_graph()
    profile = with_core(
        load_profile(name),
        max_neurons=64,
        synapse_mem_bits=6000,
        max_fanin_axons=200,
        max_fanout_edges=400,
    )
    placement = partition(graph, profile)
    a, b = placement.table("lif_a"), placement.table("lif_b")
    shared = cores_of(a) & cores_of(b)
    assert shared == cores_of(a)  # every slice of lif_a sits on a core of lif_b
    assert placement.cores_used == len(cores_of(b))
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]
    # the shared cores hold both groups' neurons, within the limits the checker re-derived
    assert max(report.usage[c]["fanout"] for c in shared) <= 400
    assert max(report.usage[c]["syn_bits"] for c in shared) <= 6000


def with_graded_bits(profile: HardwareProfile, bits: int) -> HardwareProfile:
    num = profile.numerics.model_copy(update={"graded_spike_bits": Quantity(v=bits)})
    return profile.model_copy(update={"numerics": num})


# wide_conv_graph: part k holds c channels of a 3x3 and of a 1x1 conv on spikes, 8-bit
# weights (|w| <= 127): |partial| <= c * (9 + 1) * 127 = 1270 c, so 12 signed bits need c = 1.


def test_partial_sums_narrower_than_graded_spikes_get_more_parts() -> None:
    graph = wide_conv_graph()
    profile = with_graded_bits(small_fanin("loihi2"), 12)
    placement = partition(graph, profile)
    assert placement.table("lif1").parts == 16  # one channel of each op per part
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]


def test_checker_flags_partial_sums_wider_than_graded_spikes() -> None:
    graph = wide_conv_graph()
    placement = partition(graph, small_fanin("loihi2"))  # 24-bit graded spikes
    parts = placement.table("lif1").parts
    assert parts < 16
    report = check_placement(graph, placement, with_graded_bits(small_fanin("loihi2"), 12))
    widest = -(-16 // parts) * 1270
    assert f"partial sums need {widest.bit_length() + 1} bits > 12 graded" in " ".join(
        report.violations
    )


@pytest.mark.parametrize("strategy", ["optimized", "sequential"])
def test_too_wide_partial_sums_error_names_layer_bits_and_fixes(strategy: str) -> None:
    profile = with_graded_bits(small_fanin("loihi2"), 11)
    with pytest.raises(PartitionError) as err:
        partition(wide_conv_graph(), profile, strategy=strategy)
    text = str(err.value)
    assert "layer conv (neurons lif1" in text
    assert "needs 12-bit partial sums even split into 16 parts" in text
    assert "graded spikes carry 11 bits" in text
    assert "numerics.weight_bits" in text and "numerics.graded_spike_bits" in text


def test_sad_shaped_graph_on_tight_cores_shares_splits_and_checks() -> None:
    graph = sad_shaped_graph(scale=0.05, width=0.1, images=1)
    profile = with_core(
        load_profile("loihi2"),
        max_neurons=64,
        synapse_mem_bits=20_000,
        max_fanin_axons=150,
        max_fanout_edges=300,
    )
    placement = partition(graph, profile, chips=10**6)
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]
    owners: dict[int, set[str]] = {}
    for t in placement.slices:
        for core in cores_of(t):
            owners.setdefault(core, set()).add(t.group)
    assert sum(len(groups) > 1 for groups in owners.values()) >= 10
    assert any(t.parts > 1 for t in placement.slices)
    assert placement.cores_used == len(owners)


def test_lower_bound_counts_one_fan_out_edge_per_read_neuron() -> None:
    graph = starved_producer_graph()  # lif_b reads all 512 neurons of lif_a
    profile = with_core(
        load_profile("loihi1"),
        max_neurons=64,
        synapse_mem_bits=10**7,
        max_fanin_axons=10**4,
        max_fanout_edges=16,
    )
    placement = partition(graph, profile)
    # neurons: (512 + 1024) / 64 = 24 cores; fan-out: 512 read neurons / 16 edges = 32
    assert placement.core_lower_bound == 32
    assert placement.cores_used >= 32
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]
