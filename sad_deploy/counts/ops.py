"""`OpCounts`, the per-(node, core, step) record, and its field table (see `sad_deploy.counts`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass
from types import MappingProxyType
from typing import Any, Final

from sad_deploy.errors import ArtifactError, ExecutionError

CoreId = int | None
"""System-wide core index (chip-major), or `HOST` (None) for host work."""

HOST: Final[None] = None
"""Core id of work done on the host or an embedded CPU."""

CellKey = tuple[str, CoreId, int]
"""(node name, core id, time step) of one `CountTable` cell."""


@dataclass(frozen=True, slots=True)
class OpCounts:
    """Counts of one node, core or step (field meanings: see the module docstring)."""

    ac: int = 0
    mac_dense: int = 0
    mac_effective: int = 0
    neuron_updates_active: int = 0
    neuron_updates_inactive: int = 0
    spikes: int = 0
    packets: int = 0
    packets_in: int = 0
    intra_tile_packets: int = 0
    hops_ew: int = 0
    hops_ns: int = 0
    chip_crossings: int = 0
    partial_sum_packets: int = 0
    host_flops: int = 0
    host_bytes_in: int = 0
    host_bytes_out: int = 0

    def __post_init__(self) -> None:
        for name in FIELD_NAMES:
            value = getattr(self, name)
            # bool is an int subclass but a count of True is a bug in the caller.
            if type(value) is not int or value < 0:
                raise ExecutionError(
                    f"OpCounts.{name} must be a non-negative int, got {value!r}; "
                    "counts are whole numbers of events"
                )
        if self.mac_effective > self.mac_dense:
            raise ExecutionError(
                f"OpCounts.mac_effective ({self.mac_effective}) exceeds mac_dense "
                f"({self.mac_dense}); effective MACs are a subset of the dense ones"
            )

    def __add__(self, other: OpCounts) -> OpCounts:
        """Field-wise sum."""
        if not isinstance(other, OpCounts):
            return NotImplemented
        return OpCounts(*(getattr(self, n) + getattr(other, n) for n in FIELD_NAMES))

    def __radd__(self, other: object) -> OpCounts:
        """`0 + counts` (what `sum()` starts from) is `counts`."""
        if isinstance(other, int) and not isinstance(other, bool) and other == 0:
            return self
        return NotImplemented

    def __mul__(self, times: int) -> OpCounts:
        """The counts of `times` repetitions: every field multiplied by `times` (an int >= 0)."""
        if type(times) is not int:
            return NotImplemented
        if times < 0:
            raise ExecutionError(f"OpCounts repeat count must be >= 0, got {times}")
        return OpCounts(*(getattr(self, n) * times for n in FIELD_NAMES))

    __rmul__ = __mul__

    @property
    def is_zero(self) -> bool:
        """Whether every count is zero."""
        return not any(getattr(self, n) for n in FIELD_NAMES)

    @property
    def neuron_updates(self) -> int:
        """All neuron updates, active + inactive."""
        return self.neuron_updates_active + self.neuron_updates_inactive

    def to_dict(self) -> dict[str, int]:
        """Every field by name (zeros included), in declaration order."""
        return {n: getattr(self, n) for n in FIELD_NAMES}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> OpCounts:
        """Inverse of `to_dict`; missing fields are 0, unknown ones are refused."""
        unknown = sorted(set(data) - set(FIELD_NAMES))
        if unknown:
            raise ArtifactError(
                f"unknown OpCounts field(s) {unknown}; known fields: {', '.join(FIELD_NAMES)}"
            )
        return cls(**{n: data[n] for n in FIELD_NAMES if n in data})


FIELD_NAMES: Final[tuple[str, ...]] = tuple(f.name for f in fields(OpCounts))
"""Names of the `OpCounts` fields, in declaration order."""

_FIELD_INDEX: Final[Mapping[str, int]] = MappingProxyType({n: i for i, n in enumerate(FIELD_NAMES)})

ZERO: Final[OpCounts] = OpCounts()
"""All-zero counts."""


def plain(obj: object) -> Any:
    """JSON-ready copy of a counts or report object: dataclasses and mappings become dicts,
    tuples lists; properties are not included."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, Mapping):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [plain(v) for v in obj]
    return obj
