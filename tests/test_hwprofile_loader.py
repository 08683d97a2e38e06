"""The profile loader on files: one error line per problem, YAML quirks, lookup by name."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml
from pydantic import ValidationError

from sad_deploy import hwprofile as hp
from sad_deploy.errors import ProfileError
from sad_deploy.hwprofile import list_profiles, load_profile, validate_files
from tests.hwprofile_files import broken_profile, loihi1_raw, write_profile

# ---- error lines -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("section", "key", "value", "field", "expected", "got"),
    [
        ("chip", "cores", "many", "chip.cores", "expected a number or {v:", "'many'"),
        (
            "energy",
            "synop_pj",
            {"v": -1, "kind": "sim", "src": "D18"},
            "energy.synop_pj",
            "expected a value >= 0",
            "'v': -1",
        ),
        (
            "energy",
            "synop_pj",
            {"v": 1, "kind": "sim"},
            "energy.synop_pj",
            "expected both `kind` and `src`",
            "'kind': 'sim'",
        ),
        (
            "energy",
            "synop_pj",
            23.6,
            "energy.synop_pj",
            "energy, latency and power values need a kind and a source",
            "23.6",
        ),
        (
            "energy",
            "synop_pj",
            {"v": 1, "kind": "sim", "src": "NOPE"},
            "energy.synop_pj.src",
            "expected a key of the sources table (D18, D21",
            "'NOPE'",
        ),
        (
            "energy",
            "synop_jp",
            {"v": 1, "kind": "sim", "src": "D18"},
            "energy.synop_jp",
            "no such field",
            "'v': 1",
        ),
        (
            "energy",
            "synop_pj",
            {"v": 1, "kind": "guess", "src": "D18"},
            "energy.synop_pj.kind",
            "expected 'spec', 'sim', 'meas', 'vendor', 'derived' or 'est'",
            "'guess'",
        ),
        (
            "numerics",
            "overflow",
            "clip",
            "numerics.overflow",
            "expected 'saturate' or 'wrap'",
            "'clip'",
        ),
        ("numerics", "decay_bits", 2.5, "numerics.decay_bits", "expected a whole number", "2.5"),
        ("chip", "cores", 1000, "chip", "cores_per_tile >= cores", "1000"),
    ],
)
def test_broken_profile_error_line(
    tmp_path: Path, section: str, key: str, value: object, field: str, expected: str, got: str
) -> None:
    path = broken_profile(tmp_path, section, key, value)
    lines = validate_files([path])
    assert len(lines) == 1, lines
    prefix = f"{path}: {field}: "
    assert lines[0].startswith(prefix), lines[0]
    assert expected in lines[0]
    assert lines[0].endswith(")")
    assert got in lines[0].split(" (got ", 1)[1]


def test_several_problems_give_several_lines(tmp_path: Path) -> None:
    data = copy.deepcopy(loihi1_raw())
    data["energy"]["synop_pj"] = {"v": -1, "kind": "sim", "src": "D18"}
    data["latency"]["synop_ns"] = "fast"
    data["core"]["typo"] = 1
    lines = validate_files([write_profile(tmp_path, "many.yaml", data)])
    fields = sorted(line.split(": ")[1] for line in lines)
    assert fields == ["core.typo", "energy.synop_pj", "latency.synop_ns"]


def test_bad_yaml_names_file_and_line(tmp_path: Path) -> None:
    path = write_profile(
        tmp_path, "bad.yaml", "schema_version: 1\nchip:\n  cores: [1, 2\nname: x\n"
    )
    (line,) = validate_files([path])
    assert line.startswith(f"{path}:4:") and "invalid YAML" in line


def test_duplicate_key_is_refused(tmp_path: Path) -> None:
    path = write_profile(tmp_path, "dup.yaml", "name: a\nsources: {}\nname: b\n")
    (line,) = validate_files([path])
    assert line.startswith(f"{path}:3:1: invalid YAML: duplicate key 'name'")


def test_yaml_on_is_not_a_boolean(tmp_path: Path) -> None:
    data = copy.deepcopy(loihi1_raw())
    del data["description"]
    profile = load_profile(
        write_profile(tmp_path, "on.yaml", yaml.safe_dump(data) + "description: ON\n")
    )
    assert profile.description == "ON"


def test_inheritance_cycle_and_unknown_parent(tmp_path: Path) -> None:
    a = write_profile(tmp_path, "cyc-a.yaml", {"name": "cyc-a", "inherits": "cyc-b"})
    write_profile(tmp_path, "cyc-b.yaml", {"name": "cyc-b", "inherits": "cyc-a"})
    orphan = write_profile(tmp_path, "orphan.yaml", {"name": "orphan", "inherits": "no-such-chip"})
    cycle, missing = validate_files([a, orphan])
    assert cycle == f"{a}: inherits: expected no inheritance cycle (got cyc-a -> cyc-b -> cyc-a)"
    assert missing.startswith(f"{orphan}: inherits: expected the name of a profile")
    assert missing.endswith("(got 'no-such-chip')")


def test_missing_file_and_top_level_list(tmp_path: Path) -> None:
    listed = write_profile(tmp_path, "list.yaml", "- 1\n- 2\n")
    lines = validate_files([tmp_path / "absent.yaml", listed])
    assert lines == [
        f"{tmp_path / 'absent.yaml'}: (file): expected an existing YAML file (got nothing)",
        f"{listed}: (top level): expected a mapping of profile fields (got list)",
    ]


def test_load_profile_raises_profile_error_never_validation_error(tmp_path: Path) -> None:
    path = broken_profile(tmp_path, "energy", "synop_pj", {"v": -1, "kind": "sim", "src": "D18"})
    with pytest.raises(ProfileError, match=r"energy\.synop_pj: expected a value >= 0") as info:
        load_profile(path)
    assert str(path) in str(info.value)
    assert not isinstance(info.value, ValidationError)


def test_unknown_profile_name_lists_shipped() -> None:
    with pytest.raises(ProfileError, match=r"shipped profiles: .*loihi2"):
        load_profile("loihi9")
    assert load_profile("loihi2.yaml").name == "loihi2"
    with pytest.raises(ProfileError, match="no such profile file"):
        load_profile("nowhere/loihi9.yaml")


def test_env_var_overrides_profile_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = copy.deepcopy(loihi1_raw())
    data["name"] = "mychip"
    write_profile(tmp_path, "mychip.yaml", data)
    monkeypatch.setenv(hp.ENV_VAR, str(tmp_path))
    assert list_profiles() == ["mychip"]
    assert load_profile("mychip").name == "mychip"
