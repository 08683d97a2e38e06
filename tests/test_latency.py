"""Tests of the barrier-synchronised latency model on hand examples, and of its adapter."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from sad_deploy import latency
from sad_deploy.counts import ZERO, CountTable, OpCounts
from sad_deploy.errors import ExecutionError, PartitionError, ProfileError
from sad_deploy.hwprofile import HardwareProfile, Quantity, load_profile

NS = 1e-9


def _update(profile: HardwareProfile, section: str, **values: object) -> HardwareProfile:
    part = getattr(profile, section).model_copy(update=values)
    return profile.model_copy(update={section: part})


def _two_cores() -> dict[int, list[OpCounts]]:
    # Cores 0 and 1 share tile 0 of loihi1.
    return {
        0: [
            OpCounts(
                neuron_updates_active=10, ac=100, packets=2, packets_in=1, hops_ew=3, hops_ns=1
            )
        ],
        1: [OpCounts(neuron_updates_inactive=10, packets=1, packets_in=2, intra_tile_packets=1)],
    }


def test_two_cores_one_step_slower_core_is_critical() -> None:
    r = latency.estimate(_two_cores(), load_profile("loihi1"))
    # Core 0: 10 x 8.4 + 100 x 3.5 = 434 ns; core 1: 10 x 5.3 = 53 ns (Davies 2018 Table 2).
    (step,) = r.steps
    assert step.compute_ns == pytest.approx(434.0)
    assert step.critical_core == 0 and r.critical_core == 0
    assert r.critical_core_per_step == (0,)
    # Drain model: core 0 sends 3 E-W hops x 4.1 + 1 N-S hop x 6.5; core 1 one within-tile 2.1.
    assert step.network_ns == pytest.approx(18.8)
    # One tile: barrier 113 ns.
    assert step.sync_ns == pytest.approx(113.0)
    assert r.tiles_used == 1 and r.chips_used == 1
    assert r.total_s == pytest.approx((434 + 18.8 + 113) * NS)
    assert r.per_step_s == pytest.approx(((434 + 18.8 + 113) * NS,))
    assert r.breakdown_s["compute"] == pytest.approx(434 * NS)
    assert r.breakdown_s["barrier"] == pytest.approx(113 * NS)
    assert r.breakdown_s["host"] == 0.0
    assert r.core_compute_s[1] == pytest.approx(53 * NS)
    paths = {u.path for u in r.fields_used}
    assert {"latency.barrier", "latency.synop_ns", "latency.hop_north_south_ns"} <= paths
    data = json.loads(json.dumps(r.to_dict()))
    assert data["steps"][0]["critical_core"] == 0 and data["breakdown_s"]["host"] == 0.0


def test_barrier_grows_with_tiles_used() -> None:
    r = latency.estimate(_two_cores(), load_profile("loihi1"), tiles_used=32)
    assert r.steps[0].sync_ns == pytest.approx(465.0)
    with pytest.raises(PartitionError, match="tiles_used=1 but the counted cores span 2"):
        latency.estimate({0: [ZERO], 4: [ZERO]}, load_profile("loihi1"), tiles_used=1)


def test_multichip_barrier_added_when_more_than_one_chip() -> None:
    p = load_profile("loihi2-kapoho-point")
    one = latency.estimate({0: [OpCounts(ac=1)], 1: [OpCounts(ac=1)]}, p)
    two = latency.estimate({0: [OpCounts(ac=1)], 128: [OpCounts(ac=1)]}, p)
    assert one.chips_used == 1 and two.chips_used == 2
    assert one.steps[0].sync_ns == pytest.approx(113.0)
    # Below 256 chips the (est) multi-chip barrier is flat at 14.3 us.
    assert two.steps[0].sync_ns == pytest.approx(113.0 + 14_300.0)
    assert "latency.barrier_multichip" in {u.path for u in two.fields_used}
    eight = latency.estimate({0: [ZERO]}, p, chips_used=8)
    assert eight.steps[0].sync_ns == pytest.approx(113.0 + 14_300.0)


def test_overall_critical_core_is_the_most_often_slowest() -> None:
    slow, fast = OpCounts(ac=10), OpCounts(ac=1)
    rows = {0: [slow, fast, fast], 1: [fast, slow, slow]}
    r = latency.estimate(rows, load_profile("loihi1"))
    assert r.critical_core_per_step == (0, 1, 1)
    assert r.critical_core == 1
    assert len(r.per_step_s) == 3


def test_parallel_neuron_update_takes_one_update_time() -> None:
    p = _update(load_profile("loihi1"), "core", neuron_update="parallel")
    r = latency.estimate({0: [OpCounts(neuron_updates_active=10, neuron_updates_inactive=5)]}, p)
    assert r.steps[0].compute_ns == pytest.approx(8.4)


def test_host_time_unknown_without_host_speed_and_known_with_it() -> None:
    p = load_profile("loihi1")
    rows = {0: [OpCounts(ac=1, mac_dense=10)]}  # binary-spike chip: the MACs are host work
    r = latency.estimate(rows, p, host_flops=990)
    assert r.host_ops == 1000 and r.host_s is None
    assert r.total_s == pytest.approx(r.per_step_s[0])
    assert any("not timed" in n for n in r.notes)
    timed = _update(p, "latency", mac_ns=Quantity(v=2.0, kind="est", src="H14"))
    r2 = latency.estimate(rows, timed, host_flops=990)
    assert r2.host_s == pytest.approx(2000 * NS)
    assert r2.total_s == pytest.approx(r2.per_step_s[0] + 2000 * NS)


def test_fixed_tick_and_realtime_throttle() -> None:
    tn = load_profile("truenorth")
    r = latency.estimate({0: [OpCounts(ac=5)] * 2}, tn)
    # TrueNorth publishes no per-event latencies: each step is one 1 ms tick.
    assert r.total_s == pytest.approx(2e-3)
    assert r.breakdown_s["compute"] is None and r.critical_core is None
    assert any("busy time unknown" in n for n in r.notes)
    slow = _update(tn, "latency", synop_ns=Quantity(v=300_000, kind="est", src="M14"))
    r2 = latency.estimate({0: [OpCounts(ac=5), OpCounts(ac=1)]}, slow)
    assert r2.per_step_s == pytest.approx((1.5e-3, 1e-3))
    assert any("1 of 2 steps overrun" in n for n in r2.notes)
    throttled = _update(
        load_profile("loihi1"),
        "timestep",
        realtime_step_ns=Quantity(v=1_000_000, kind="spec", src="D21"),
    )
    r3 = latency.estimate({0: [OpCounts(ac=1)]}, throttled)
    assert r3.total_s == pytest.approx(1e-3)


def test_refusals() -> None:
    with pytest.raises(ProfileError, match="async"):
        latency.estimate({0: [OpCounts(ac=1)]}, load_profile("speck"))
    # the abstract chip has no core count: its refusal is the missing clock, not core 0
    with pytest.raises(ProfileError, match=r"timestep\.mode is async"):
        latency.estimate({0: [OpCounts(ac=1)]}, load_profile("abstract-45nm"))
    with pytest.raises(ExecutionError, match="different lengths"):
        latency.estimate({0: [ZERO], 1: [ZERO, ZERO]}, load_profile("loihi1"))
    with pytest.raises(ExecutionError, match="send 1 packets but receive 0"):
        latency.estimate({0: [OpCounts(packets=1)]}, load_profile("loihi1"))
    no_syn = _update(load_profile("loihi1"), "latency", synop_ns=None)
    with pytest.raises(ProfileError, match=r"latency\.synop_ns is unknown"):
        latency.estimate({0: [OpCounts(ac=1)]}, no_syn)


def test_unknown_exclude_times_the_known_events_and_lists_the_rest() -> None:
    no_syn = _update(load_profile("loihi1"), "latency", synop_ns=None)
    rows = {0: [OpCounts(ac=5, neuron_updates_active=2)]}
    bound = latency.estimate_steps(rows, no_syn, unknown="exclude")
    without_ac = latency.estimate({0: [OpCounts(neuron_updates_active=2)]}, no_syn)
    assert bound.total_s == pytest.approx(without_ac.total_s)
    (line,) = bound.excluded
    assert "latency.synop_ns" in line and "5 events" in line
    assert latency.estimate({0: [OpCounts(neuron_updates_active=2)]}, no_syn).excluded == ()


@dataclass(frozen=True)
class _Result:
    per_core_steps: Mapping[int, Sequence[OpCounts]]


@dataclass(frozen=True)
class _ResultWithHost:
    per_core_steps: Mapping[int, Sequence[OpCounts]]
    host_flops: int


@dataclass(frozen=True)
class _Placement:
    tiles_used: int
    chips_used: int


def test_adapter_takes_any_result_and_placement() -> None:
    p = load_profile("loihi1")
    rows = _two_cores()
    direct = latency.estimate(rows, p, tiles_used=4, chips_used=1)
    via = latency.estimate(_Result(rows), _Placement(tiles_used=4, chips_used=1), p)
    assert via == direct
    assert latency.estimate_run(_Result(rows), _Placement(4, 1), p) == direct
    host = latency.estimate(_ResultWithHost(rows, 7), _Placement(4, 1), p)
    assert host.host_ops == 7
    with pytest.raises(TypeError):
        latency.estimate(_Result(rows), _Placement(4, 1))  # type: ignore[call-overload]


def test_count_table_feeds_latency() -> None:
    table = CountTable.from_cells(
        [
            (("lif", 0, 0), OpCounts(neuron_updates_active=1)),
            (("conv", 1, 2), OpCounts(ac=2)),
            (("splat", None, 0), OpCounts(host_flops=3)),
        ]
    )
    r = latency.estimate(
        table.per_core_steps(), load_profile("loihi1"), host_flops=table.host.host_flops
    )
    assert len(r.steps) == 3 and r.critical_core_per_step == (0, None, 1)
    assert r.host_ops == 3


def test_partial_sum_packets_take_the_network_time_of_their_hops() -> None:
    # A part core sends 2 partial sums 1 E-W hop each to its soma core (loihi1: 4.1 ns a hop).
    sent = OpCounts(packets=2, partial_sum_packets=2, hops_ew=2)
    (step,) = latency.estimate(
        {0: [sent], 1: [OpCounts(packets_in=2)]}, load_profile("loihi1")
    ).steps
    assert step.network_ns == pytest.approx(2 * 4.1)


@pytest.mark.parametrize("neuron", ["serial", "parallel"])
def test_array_cells_give_the_report_of_the_rows(neuron: str) -> None:
    # Random sparse cells over 40 cores (some idle in some steps, one idle always), 6 steps.
    rng = np.random.default_rng(0)
    cells = []
    for core in range(40):
        for step in range(6):
            if core == 7 or rng.random() < 0.4:
                continue
            values = {f: int(rng.integers(0, 50)) for f in ("ac", "spikes", "packets_in")}
            values["mac_dense"] = int(rng.integers(0, 20))
            values["mac_effective"] = int(rng.integers(0, values["mac_dense"] + 1))
            values["neuron_updates_active"] = int(rng.integers(0, 3))
            values["hops_ew"] = int(rng.integers(0, 9))
            cells.append((("n", core, step), OpCounts(**values)))
    cells.append((("n", 7, 0), ZERO))  # a core that is used but never busy
    sent = sum(c.packets_in for _, c in cells)
    cells.append((("src", 3, 5), OpCounts(packets=sent)))
    table = CountTable.from_cells(cells)
    profile = _update(load_profile("loihi2"), "core", neuron_update=neuron)
    rows = latency.estimate_steps(table.per_core_steps(), profile, unknown="exclude")
    arrays = latency.estimate_steps(table.core_steps(), profile, unknown="exclude")
    assert arrays == rows
    assert 7 in arrays.core_compute_s and arrays.core_compute_s[7] == 0.0
    assert arrays.critical_core is not None and arrays.total_s > 0
