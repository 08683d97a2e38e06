"""Tests of the hardware-profile schema, the shipped profiles, inheritance and the accessors."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from pydantic import BaseModel, ValidationError

from sad_deploy import hwprofile as hp
from sad_deploy.errors import ProfileError
from sad_deploy.hwprofile import (
    HardwareProfile,
    Quantity,
    list_profiles,
    load_profile,
    profiles_dir,
    validate_files,
)
from tests.hwprofile_files import loihi1_raw, write_profile

SHIPPED = (
    "abstract-45nm",
    "loihi1",
    "loihi1-sanafe",
    "loihi2",
    "loihi2-hala-point",
    "truenorth",
    "speck",
    "spinnaker2",
)


# ---- shipped profiles --------------------------------------------------------------------


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_profile_loads_and_is_named_after_its_file(name: str) -> None:
    profile = load_profile(name)
    assert profile.name == name
    assert profile.origin is not None and profile.origin.stem == name


def test_list_profiles_and_validate_files_on_shipped() -> None:
    assert set(SHIPPED) <= set(list_profiles())
    assert validate_files(sorted(profiles_dir().glob("*.yaml"))) == []


@pytest.mark.parametrize("name", SHIPPED)
def test_every_cost_leaf_is_sourced(name: str) -> None:
    profile = load_profile(name)
    costs = {p: q for p, q in profile.quantities().items() if p.startswith(("energy", "latency"))}
    assert costs, "a profile without any cost"
    for path, q in costs.items():
        assert q.kind in hp.KINDS, path
        assert q.src in profile.sources, path


def test_abstract_profile_has_literature_mac_and_ac() -> None:
    profile = load_profile("abstract-45nm")
    assert profile.require("energy.mac_pj") == pytest.approx(4.6)
    assert profile.require("energy.ac_pj") == pytest.approx(0.9)
    assert profile.is_unconstrained
    assert profile.accepts_graded_input
    assert profile.total_cores is None
    assert profile.capacity().neurons is None


def test_loihi1_capacity_geometry_and_barrier() -> None:
    p = load_profile("loihi1")
    assert (p.n_tiles, p.total_cores, p.is_unconstrained) == (32, 128, False)
    cap = p.capacity()
    assert (cap.neurons, cap.synapse_mem_bits, cap.fanin_axons) == (1024, 1048576, 4096)
    assert cap.synapses == 1048576 // 16
    # 4 cores per tile, tiles numbered x-first on the 8 x 4 grid.
    assert p.core_xy(0) == p.core_xy(3) == (0, 0)
    assert p.core_xy(4) == (1, 0)
    assert p.core_xy(127) == (7, 3)
    assert p.tile_hops(0, 127) == (7, 3)
    assert p.barrier_ns(1) == pytest.approx(113)
    assert p.barrier_ns(32) == pytest.approx(465)
    assert p.barrier_ns(16) == pytest.approx(113 + 15 * (465 - 113) / 31)
    assert p.multichip_barrier_ns(1) == 0.0
    assert not p.accepts_graded_input
    with pytest.raises(ProfileError, match="core index 128"):
        p.core_xy(128)


def test_hala_point_system_helpers() -> None:
    p = load_profile("loihi2-hala-point")
    assert p.chips == 1152
    assert p.cores_per_chip == 122
    assert p.total_cores == 140544
    assert p.split_core(122) == (1, 0)
    assert p.chip_coords(0) == (0, 0, 0)
    assert p.chip_coords(1151) == (7, 11, 11)
    assert p.chip_hops(0, 1151) == 7 + 11 + 11
    # Beyond the last measured point the multi-chip barrier extrapolates linearly.
    assert p.multichip_barrier_ns(1152) == pytest.approx(16200 + 384 * 1900 / 512)


def test_speck_per_core_limits_and_crossbar() -> None:
    p = load_profile("speck")
    assert p.capacity(0).neurons == 65536
    assert p.capacity(5).synapse_mem_bits == 64 * 1024 * 8
    assert p.capacity(8).synapses == 16 * 1024
    assert p.capacity(0).dest_cores == 2
    assert p.tile_hops(0, 8) == (0, 0)
    assert p.core.conv_weight_sharing


def test_graded_input_follows_graded_spike_bits() -> None:
    assert load_profile("loihi2").accepts_graded_input
    assert not load_profile("truenorth").accepts_graded_input


# ---- inheritance -------------------------------------------------------------------------


def test_loihi2_inherits_loihi1_and_overrides() -> None:
    l1, l2 = load_profile("loihi1"), load_profile("loihi2")
    assert l2.inherits == "loihi1"
    # Inherited unchanged.
    assert l2.numerics.decay_bits == l1.numerics.decay_bits
    assert l2.chip.cores_per_tile == 4
    assert l2.chip.mesh.width_tiles == 8
    # Child wins, including an explicit null.
    assert l2.require("energy.synop_pj") == pytest.approx(6.8)
    assert l1.value("energy.synop_learning_pj") == pytest.approx(120)
    assert l2.value("energy.synop_learning_pj") is None
    # Mesh provenance merged key by key: topology from the parent, kind from the child.
    assert (l2.chip.mesh.topology, l2.chip.mesh.kind) == ("mesh2d", "est")
    assert {"D18", "IB21", "HP24"} <= set(l2.sources)


def test_inherits_sibling_file_first(tmp_path: Path) -> None:
    parent = copy.deepcopy(loihi1_raw())
    parent["name"] = "myparent"
    parent["energy"]["synop_pj"] = {"v": 1.0, "kind": "est", "src": "D18"}
    write_profile(tmp_path, "myparent.yaml", parent)
    child = {"schema_version": 1, "name": "mychild", "inherits": "myparent"}
    profile = load_profile(write_profile(tmp_path, "mychild.yaml", child))
    assert profile.name == "mychild"
    assert profile.require("energy.synop_pj") == 1.0


def test_child_must_name_itself(tmp_path: Path) -> None:
    path = write_profile(tmp_path, "noname.yaml", {"inherits": "loihi1"})
    assert validate_files([path]) == [
        f"{path}: name: expected a value (required field) (got nothing)"
    ]


def test_deep_merge_semantics() -> None:
    base = {"a": {"b": 1, "c": [1, 2]}, "d": 3}
    child = {"a": {"c": [9], "e": None}, "d": None}
    assert hp.deep_merge(base, child) == {"a": {"b": 1, "c": [9], "e": None}, "d": None}


# ---- accessors ---------------------------------------------------------------------------


def test_require_null_names_profile_path_and_fix() -> None:
    p = load_profile("loihi2")
    assert p.value("energy.hop_chip_pj") is None
    with pytest.raises(ProfileError) as info:
        p.require("energy.hop_chip_pj")
    msg = str(info.value)
    assert msg.startswith("loihi2: energy.hop_chip_pj is unknown (null); set it in the profile")
    assert "pick a profile that defines it" in msg
    with pytest.raises(ProfileError, match=r"latency\.barrier"):
        load_profile("truenorth").barrier_ns(4)


def test_require_on_bad_path_is_a_key_error() -> None:
    p = load_profile("loihi1")
    with pytest.raises(KeyError, match=r"energy\.nope"):
        p.require("energy.nope")
    with pytest.raises(KeyError, match="not a numeric leaf"):
        p.require("energy.include_memory")
    assert p.require_int("core.max_neurons") == 1024
    assert str(p.source_of("energy.synop_pj")).startswith("sim, D18: Davies")


def test_profiles_are_frozen() -> None:
    p = load_profile("loihi1")
    with pytest.raises(ValidationError):
        p.name = "other"
    q = p.energy.synop_pj
    assert isinstance(q, Quantity)
    with pytest.raises(ValidationError):
        q.v = 0


def test_direct_construction_checks_sources() -> None:
    data = copy.deepcopy(loihi1_raw())
    data["energy"]["synop_pj"]["src"] = "NOPE"
    with pytest.raises(ValidationError, match=r"energy\.synop_pj\.src"):
        HardwareProfile.model_validate(data)


def _models(root: type[BaseModel]) -> set[type[BaseModel]]:
    seen: set[type[BaseModel]] = set()
    todo = [root]
    while todo:
        model = todo.pop()
        if model in seen:
            continue
        seen.add(model)
        for field in model.model_fields.values():
            todo.extend(
                t
                for t in _leaf_types(field.annotation)
                if isinstance(t, type) and issubclass(t, BaseModel)
            )
    return seen


def _leaf_types(annotation: object) -> list[object]:
    args = getattr(annotation, "__args__", None)
    if not args:
        origin = getattr(annotation, "__origin__", None)
        return [origin if origin is not None else annotation]
    return [leaf for arg in args for leaf in _leaf_types(arg)]


def test_every_schema_field_has_a_description() -> None:
    models = _models(HardwareProfile)
    assert {hp.Energy, hp.Latency, hp.Core, hp.Numerics, hp.Barrier, Quantity} <= models
    for model in models:
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name} has no description"
