"""Tests of the energy model: profile accounting on hand-computed counts and the 45 nm recipes."""

from __future__ import annotations

import json

import pytest

from sad_deploy import energy
from sad_deploy.counts import OpCounts
from sad_deploy.energy import HOROWITZ_45NM, LayerRecord
from sad_deploy.errors import ConfigError, ProfileError
from sad_deploy.hwprofile import HardwareProfile, Quantity, load_profile

PJ = 1e-9  # mJ per pJ


def _with_energy(profile: HardwareProfile, **values: Quantity | None) -> HardwareProfile:
    return profile.model_copy(update={"energy": profile.energy.model_copy(update=values)})


def test_loihi1_hand_example_is_exact() -> None:
    r = energy.estimate(
        OpCounts(ac=1000, neuron_updates_active=10, hops_ew=5), load_profile("loihi1")
    )
    # 1000 x 23.6 pJ + 10 x 81 pJ + 5 x 3.0 pJ (Davies 2018 Table 2).
    assert r.total_mj == pytest.approx(24_425 * PJ, rel=1e-12)
    assert r.breakdown_mj["synaptic"] == pytest.approx(23_600 * PJ, rel=1e-12)
    assert r.breakdown_mj["neuron"] == pytest.approx(810 * PJ, rel=1e-12)
    assert r.breakdown_mj["routing"] == pytest.approx(15 * PJ, rel=1e-12)
    assert r.breakdown_mj["host"] == 0.0 and r.breakdown_mj["static"] == 0.0
    assert list(r.breakdown_mj) == list(energy.TERMS)
    used = {u.path: u for u in r.fields_used}
    assert set(used) == {
        "energy.synop_pj",
        "energy.neuron_update_active_pj",
        "energy.hop_east_west_pj",
    }
    assert (used["energy.synop_pj"].kind, used["energy.synop_pj"].src) == ("sim", "D18")
    assert used["energy.synop_pj"].count == 1000
    assert any(e.startswith("static:") for e in r.excluded)
    data = json.loads(json.dumps(r.to_dict()))
    assert data["breakdown_mj"]["synaptic"] == pytest.approx(23_600 * PJ)
    assert data["fields_used"][0]["path"] == "energy.synop_pj"


def test_loihi1_routing_host_and_static_terms() -> None:
    p = load_profile("loihi1")
    counts = OpCounts(
        packets=4, packets_in=4, intra_tile_packets=2, hops_ns=3, mac_dense=10, host_flops=5
    )
    r = energy.estimate(counts, p, latency_s=2e-3)
    # Within-tile 2 x 1.7 + N-S 3 x 4.0 (packet out/in cost 0, est); binary-spike chip: the
    # 10 real-input MACs run on the host with the 5 host FLOPs at 4.6 pJ.
    assert r.mac_site == "host"
    assert r.breakdown_mj["routing"] == pytest.approx((3.4 + 12.0) * PJ)
    assert r.breakdown_mj["host"] == pytest.approx(15 * 4.6 * PJ)
    # Static per chip: 104 mW x 2 ms = 0.208 mJ.
    assert r.static_basis == "chip"
    assert r.breakdown_mj["static"] == pytest.approx(0.208)
    per_core = energy.estimate(counts, p, latency_s=2e-3, static_basis="core", cores_used=10)
    assert per_core.breakdown_mj["static"] == pytest.approx(10 * 0.82 * 2e-3)
    with pytest.raises(ConfigError, match="cores_used"):
        energy.estimate(counts, p, latency_s=1e-3, static_basis="core")


def test_abstract_45nm_matches_literature_constants() -> None:
    p = load_profile("abstract-45nm")
    counts = OpCounts(ac=1000, mac_dense=100, mac_effective=40, host_flops=10)
    r = energy.estimate(counts, p, latency_s=1.0)
    assert r.mac_site == "chip"
    assert r.breakdown_mj["synaptic"] == pytest.approx((1000 * 0.9 + 100 * 4.6) * PJ)
    assert r.breakdown_mj["host"] == pytest.approx(10 * 4.6 * PJ)
    assert r.breakdown_mj["static"] == 0.0  # 0 mW by definition of the abstract chip
    exact = energy.exact_45nm(counts, profile=p)
    assert r.total_mj == pytest.approx(exact.total_mj)
    assert energy.costs_45nm(p).mac_pj == HOROWITZ_45NM.mac_pj == 4.6
    assert energy.costs_45nm(p).ac_pj == HOROWITZ_45NM.ac_pj == 0.9


def test_graded_spike_chip_charges_effective_macs_as_synops() -> None:
    r = energy.estimate(OpCounts(mac_dense=100, mac_effective=30), load_profile("loihi2"))
    assert r.mac_site == "core"
    assert r.breakdown_mj["synaptic"] == pytest.approx(30 * 6.8 * PJ)
    assert r.breakdown_mj["host"] == 0.0


def test_needed_null_is_refused_never_zero() -> None:
    p = load_profile("loihi2")
    with pytest.raises(ProfileError, match=r"energy\.hop_chip_pj is unknown.*3 chip_crossings"):
        energy.estimate(OpCounts(chip_crossings=3), p)
    # Not needed when nothing crossed a chip boundary.
    assert energy.estimate(OpCounts(hops_ew=1), p).total_mj == pytest.approx(3.0 * PJ)
    with pytest.raises(ProfileError, match=r"energy\.synop_pj"):
        energy.estimate(OpCounts(ac=1), load_profile("speck"))
    with pytest.raises(ProfileError, match=r"energy\.barrier_pj"):
        energy.estimate(OpCounts(), load_profile("loihi1"), barriers=4)


def test_unknown_exclude_leaves_out_only_the_null_charge_and_says_so() -> None:
    p = load_profile("loihi2")
    counts = OpCounts(chip_crossings=3, hops_ew=1)
    r = energy.estimate(counts, p, unknown="exclude")
    # The known hop is charged in full; the 3 crossings are named, not priced.
    assert r.total_mj == pytest.approx(energy.estimate(OpCounts(hops_ew=1), p).total_mj)
    (line,) = r.unknown
    assert "energy.hop_chip_pj" in line and "3 events" in line and "loihi2" in line
    assert line in r.excluded
    assert energy.estimate(OpCounts(hops_ew=1), p, unknown="exclude").unknown == ()


def test_explicit_fallback_is_used_and_flagged() -> None:
    fb = _with_energy(
        load_profile("abstract-45nm"), hop_chip_pj=Quantity(v=50, kind="est", src="H14")
    )
    r = energy.estimate(OpCounts(chip_crossings=2), load_profile("loihi2"), fallback=fb)
    assert r.breakdown_mj["routing"] == pytest.approx(100 * PJ)
    (use,) = r.fields_used
    assert use.fallback == "abstract-45nm" and use.flagged


def test_est_and_derived_fields_are_listed() -> None:
    counts = OpCounts(ac=10, neuron_updates_active=2, neuron_updates_inactive=3, spikes=1)
    r = energy.estimate(counts, load_profile("loihi2"))
    kinds = {u.path: u.kind for u in r.flagged}
    assert kinds == {
        "energy.synop_pj": "derived",
        "energy.neuron_update_active_pj": "est",
        "energy.neuron_update_inactive_pj": "est",
        "energy.spike_out_pj": "est",
    }
    assert all(u.src for u in r.flagged)
    assert not energy.estimate(OpCounts(ac=1), load_profile("loihi1")).flagged


def test_paper_formula_hand_example() -> None:
    r = energy.paper_formula(1e6, 2e6)
    assert r.total_mj == pytest.approx((4.6e6 + 1.8e6) * PJ)
    assert r.terms_mj["first_layer_mac"] == pytest.approx(4.6e6 * PJ)
    layers = [
        LayerRecord(dense_ops=1000, input_firing_rate=1.0, steps=1, is_first_layer=True),
        LayerRecord(dense_ops=2000, input_firing_rate=0.1, steps=4),
        LayerRecord(dense_ops=500, input_firing_rate=0.5, steps=4),
    ]
    first, sops = energy.paper_sops(layers)
    assert first == 1000 and sops == pytest.approx(800 + 1000)
    from_layers = energy.paper_formula_from_layers(layers)
    assert from_layers.total_mj == pytest.approx((1000 * 4.6 + 1800 * 0.9) * PJ)
    with pytest.raises(ConfigError, match="firing rate"):
        energy.paper_sops([LayerRecord(dense_ops=1, input_firing_rate=1.5, steps=1)])


def test_exact_45nm_dense_and_effective_and_ann_counterpart() -> None:
    counts = OpCounts(ac=200, mac_dense=100, mac_effective=25, host_flops=4)
    dense = energy.exact_45nm(counts)
    eff = energy.exact_45nm(counts, macs="effective")
    assert dense.total_mj == pytest.approx((100 * 4.6 + 200 * 0.9 + 4 * 4.6) * PJ)
    assert eff.total_mj == pytest.approx((25 * 4.6 + 200 * 0.9 + 4 * 4.6) * PJ)
    assert dense.method == "exact_45nm_dense" and eff.ops["mac"] == 25
    ann = energy.ann_counterpart(1e9)
    assert ann.total_mj == pytest.approx(4.6)
    assert json.loads(json.dumps(ann.to_dict()))["constants"]["mac_pj"] == 4.6


def test_literature_constants_must_agree_with_a_given_profile() -> None:
    int8 = _with_energy(
        load_profile("abstract-45nm"), mac_pj=Quantity(v=0.23, kind="est", src="H14")
    )
    with pytest.raises(ProfileError, match="differ from the literature"):
        energy.paper_formula(1.0, 1.0, profile=int8)
    no_ac = _with_energy(load_profile("loihi2"), ac_pj=None)
    with pytest.raises(ProfileError, match=r"energy\.ac_pj is unknown"):
        energy.ann_counterpart(1.0, profile=no_ac)


def test_partial_sum_packets_are_charged_once_as_the_packets_they_are() -> None:
    # Partial sums of an input-channel split are packets (and hops) like spikes;
    # partial_sum_packets only names that subset, so it adds no charge of its own.
    p = load_profile("loihi1")
    spikes = OpCounts(packets=4, packets_in=4, hops_ew=2)
    psums = OpCounts(packets=3, packets_in=3, hops_ew=1, hops_ns=2, partial_sum_packets=3)
    r = energy.estimate(spikes + psums, p)
    assert r.breakdown_mj["routing"] == pytest.approx((3 * 3.0 + 2 * 4.0) * PJ)
    assert energy.estimate(OpCounts(partial_sum_packets=3), p).total_mj == 0.0
