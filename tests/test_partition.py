"""Partitioner tests: groups, fits checked by the independent checker, errors, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sad_deploy.errors import PartitionError
from sad_deploy.hwprofile import HardwareProfile, Quantity, load_profile
from sad_deploy.ir import (
    LIF,
    Add,
    BatchNorm,
    Concat,
    Conv2d,
    Graph,
    GraphBuilder,
    TensorMeta,
    examples,
)
from sad_deploy.partition import Placement, check_fits, find_groups, partition
from sad_deploy.partition.check import check_placement
from sad_deploy.partition.synthetic import sad_shaped_graph


@pytest.fixture(scope="module")
def small_sad() -> Graph:
    return sad_shaped_graph(scale=0.05, width=0.1, images=1)


def with_core(profile: HardwareProfile, **limits: float | bool) -> HardwareProfile:
    """A copy of ``profile`` with core limits replaced (numbers become quantities)."""
    update = {k: (v if isinstance(v, bool) else Quantity(v=v)) for k, v in limits.items()}
    return profile.model_copy(update={"core": profile.core.model_copy(update=update)})


def test_groups_of_conv_bn_lif() -> None:
    (group,) = find_groups(examples.conv_bn_lif_graph()).groups
    assert group.name == "lif1"
    assert group.neurons == 2 * 6 * 6
    assert [(t.kind, t.value) for t in group.terms] == [("synapse", "conv1"), ("host", "x")]
    assert set(group.owned) == {"conv1", "bn1"}


def test_membrane_readout_adds_no_neurons() -> None:
    groups = find_groups(examples.every_op_graph())
    assert groups.membrane_owner == {"mem1": "lif1"}
    assert "mem1" in groups.by_name()["lif1"].owned
    assert "mem1" not in groups.by_name()


@pytest.mark.parametrize("name", ["loihi1", "loihi2", "spinnaker2", "speck", "abstract-45nm"])
@pytest.mark.parametrize("strategy", ["optimized", "sequential"])
def test_placement_is_valid(small_sad: Graph, name: str, strategy: str) -> None:
    profile = load_profile(name)
    placement = partition(small_sad, profile, strategy=strategy)
    report = check_placement(small_sad, placement, profile)
    assert report.ok, report.violations[:5]
    placed = sum(int(np.prod(t.view)) for t in placement.slices)
    assert placed == sum(sum(u["neurons"] for u in report.usage.values()) for _ in [0])
    assert placement.cores_used >= placement.core_lower_bound


def test_no_graded_spikes_sends_real_fed_groups_to_host(small_sad: Graph) -> None:
    loihi1 = partition(small_sad, load_profile("loihi1"))
    loihi2 = partition(small_sad, load_profile("loihi2"))
    assert loihi2.host_groups == ()
    assert "future.layer1.0.lif1" in loihi1.host_groups  # its conv reads the real BEV stream
    assert "future.layer1.0.lif2" not in loihi1.host_groups  # spikes in, spikes out


def test_optimized_beats_sequential(small_sad: Graph) -> None:
    profile = load_profile("loihi2")
    opt = partition(small_sad, profile, strategy="optimized")
    seq = partition(small_sad, profile, strategy="sequential")
    assert opt.cores_used <= seq.cores_used
    assert opt.traffic.packets < seq.traffic.packets
    assert opt.traffic.spike_hops < seq.traffic.spike_hops


def test_targets_on_a_mid_sized_bev_trunk() -> None:
    graph = sad_shaped_graph(scale=0.1, width=0.25, stages=("bev",))
    profile = load_profile("loihi2")
    opt = partition(graph, profile, strategy="optimized")
    seq = partition(graph, profile, strategy="sequential")
    assert opt.chips_used > 1  # exercises the chip partition
    assert opt.traffic.packets < 0.5 * seq.traffic.packets
    assert opt.traffic.spike_hops < 0.4 * seq.traffic.spike_hops


def test_rates_weight_the_traffic(small_sad: Graph) -> None:
    profile = load_profile("loihi2")
    base = partition(small_sad, profile)
    names = [t.group for t in base.slices]
    doubled = partition(small_sad, profile, rates={n: 0.2 for n in names})
    assert doubled.traffic.packets == pytest.approx(2 * base.traffic.packets, rel=0.05)
    assert any("0.1" in note for note in base.notes)


def test_fan_in_error_names_layer_and_amounts(small_sad: Graph) -> None:
    with pytest.raises(PartitionError) as err:
        partition(small_sad, load_profile("truenorth"))
    text = str(err.value)
    assert "fan-in axons" in text and "truenorth cores hold 256" in text and "layer " in text


def test_synapse_memory_error_suggests_weight_sharing(small_sad: Graph) -> None:
    tiny = with_core(load_profile("loihi2"), synapse_mem_bits=64)
    with pytest.raises(PartitionError, match=r"synapse memory .* weight sharing"):
        partition(small_sad, tiny)


def test_too_many_chips_error() -> None:
    graph = sad_shaped_graph(scale=0.1, width=0.25, stages=("bev",))
    with pytest.raises(PartitionError, match=r"at most 1 chips; time-multiplex"):
        partition(graph, load_profile("loihi2"), chips=1, strategy="sequential")


def test_check_fits_is_a_lower_bound_and_refuses_early() -> None:
    graph = sad_shaped_graph(scale=0.1, width=0.25, stages=("bev",))
    profile = load_profile("loihi2")
    bound = check_fits(graph, profile)
    for strategy in ("sequential", "optimized"):
        assert bound <= partition(graph, profile, strategy=strategy).cores_used
    per_chip = profile.cores_per_chip or 1
    chips = -(-bound // per_chip)
    assert check_fits(graph, profile, chips=chips) == bound
    if chips > 1:
        with pytest.raises(PartitionError, match=rf"at least {bound:,} cores .* at most"):
            check_fits(graph, profile, chips=chips - 1)
    with pytest.raises(PartitionError, match=r"at least .*--multiplex-batch"):
        check_fits(sad_shaped_graph(scale=0.1, width=0.25), profile, chips=1)
    with pytest.raises(PartitionError) as err:  # already multiplexed: not suggested again
        check_fits(sad_shaped_graph(scale=0.1, width=0.25), profile, chips=1, multiplex_batch=True)
    assert "multiplex" not in str(err.value) and "--chips N" in str(err.value)


def test_weight_sharing_saves_cores() -> None:
    graph = sad_shaped_graph(scale=0.06, width=0.15, images=1, stages=("bev",))
    plain = with_core(load_profile("loihi2"), conv_weight_sharing=False)
    shared = with_core(load_profile("loihi2"), conv_weight_sharing=True)
    a, b = partition(graph, plain), partition(graph, shared)
    assert b.cores_used < a.cores_used
    assert check_placement(graph, b, shared).ok


def test_multiplexing_the_batch_cuts_encoder_cores() -> None:
    graph = sad_shaped_graph(scale=0.05, width=0.1, images=3, stages=("encoder",))
    profile = load_profile("loihi2")
    full = partition(graph, profile)
    mux = partition(graph, profile, multiplex_batch=True)
    assert mux.cores_used < full.cores_used
    assert check_placement(graph, mux, profile).ok


def test_deterministic_and_json_round_trip(small_sad: Graph, tmp_path: Path) -> None:
    profile = load_profile("loihi2")
    a, b = partition(small_sad, profile), partition(small_sad, profile)
    a.save(tmp_path / "a.json")
    b.save(tmp_path / "b.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    loaded = Placement.load(tmp_path / "a.json")
    assert loaded == a
    assert json.loads((tmp_path / "a.json").read_text())["schema"] == "sad_deploy.placement/2"
    core = int(a.slices[0].cores[0])
    chip, _, _ = a.positions.of(core)
    assert chip == core // a.cores_per_chip


# ---- property: random small conv graphs on random small profiles --------------------------


@st.composite
def conv_graphs(draw: st.DrawFn) -> Graph:
    """Chains of conv -> BN -> LIF with optional residual adds and channel concats."""
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    b = GraphBuilder()
    c = draw(st.integers(1, 4))
    hw = draw(st.integers(3, 9))
    x = b.input("x", TensorMeta((1, c, hw, hw), "float32", "spike", steps=2))
    spikes = [x]
    for i in range(draw(st.integers(1, 4))):
        k = draw(st.sampled_from([1, 3]))
        stride = draw(st.sampled_from([1, 1, 2]))
        dil = draw(st.sampled_from([1, 1, 2])) if k == 3 else 1
        cout = draw(st.integers(1, 6))
        src = spikes[-1]
        same_hw = len(spikes) > 1 and b.meta(spikes[-2]).shape[2:] == b.meta(src).shape[2:]
        if same_hw and draw(st.booleans()):
            src = b.add(f"cat{i}", Concat(axis=1), [spikes[-2], src])
        cin = b.meta(src).shape[1]
        w = b.param(f"w{i}", rng.standard_normal((cout, cin, k, k)).astype(np.float32))
        conv = Conv2d(
            weight=w, stride=(stride, stride), padding=(dil * (k // 2),) * 2, dilation=(dil, dil)
        )
        h = b.add(f"conv{i}", conv, [src])
        mean = b.param(f"m{i}", np.zeros(cout, np.float32))
        var = b.param(f"v{i}", np.ones(cout, np.float32))
        h = b.add(f"bn{i}", BatchNorm(running_mean=mean, running_var=var), [h])
        if draw(st.booleans()) and i > 0:
            w2 = b.param(f"w{i}b", rng.standard_normal((cout, cin, 1, 1)).astype(np.float32))
            side = b.add(f"side{i}", Conv2d(weight=w2, stride=(stride, stride)), [src])
            if b.meta(side).shape == b.meta(h).shape:
                h = b.add(f"add{i}", Add(), [h, side])
        spikes.append(b.add(f"lif{i}", LIF(), [h]))
    b.output("out", spikes[-1])
    return b.build()


@st.composite
def small_profiles(draw: st.DrawFn) -> HardwareProfile:
    base = load_profile(draw(st.sampled_from(["loihi1", "loihi2", "spinnaker2"])))
    return with_core(
        base,
        max_neurons=draw(st.integers(4, 64)),
        synapse_mem_bits=draw(st.integers(2_000, 40_000)),
        max_fanin_axons=draw(st.integers(20, 200)),
        max_fanout_edges=draw(st.integers(40, 400)),
        conv_weight_sharing=draw(st.booleans()),
    )


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(conv_graphs(), small_profiles(), st.sampled_from(["optimized", "sequential"]))
def test_property_every_fit_is_valid(graph: Graph, profile: HardwareProfile, strategy: str) -> None:
    try:
        placement = partition(graph, profile, strategy=strategy, chips=64)
    except PartitionError as err:
        assert "needs" in str(err)
        return
    report = check_placement(graph, placement, profile)
    assert report.ok, report.violations[:5]
