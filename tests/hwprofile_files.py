"""Profile files for the hardware-profile tests: the shipped loihi1 data, rewritten or broken."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from sad_deploy.hwprofile import profiles_dir


def loihi1_raw() -> dict[str, Any]:
    """The shipped loihi1 profile as parsed YAML (a fresh copy each call)."""
    return yaml.safe_load((profiles_dir() / "loihi1.yaml").read_text())


def write_profile(tmp_path: Path, name: str, data: dict[str, Any] | str) -> Path:
    """Write ``data`` (YAML text, or a mapping to dump) to ``tmp_path / name``."""
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def broken_profile(tmp_path: Path, section: str, key: str, value: object) -> Path:
    """A loihi1 file with ``section.key`` set to ``value``."""
    data = copy.deepcopy(loihi1_raw())
    data[section][key] = value
    return write_profile(tmp_path, f"broken-{section}-{key}.yaml", data)
