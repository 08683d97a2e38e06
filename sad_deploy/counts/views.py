"""`CodedView`: a read-only mapping key -> OpCounts over int64 key codes and count columns.

Keys are held as sorted (or otherwise ordered) int64 codes and decoded only when iterated;
counts are built only when read. A placed official run has ~10^8 cells: a Python tuple and an
OpCounts per cell would need tens of GB, the codes and columns a few bytes per cell.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np

from sad_deploy.counts.columns import Columns
from sad_deploy.counts.ops import OpCounts

Decode = Callable[[np.ndarray], list[Any]]
"""Codes -> their keys."""

Encode = Callable[[Any], int | None]
"""A key -> its code (None: no such key can exist)."""

_CHUNK = 65536


class CodedView(Mapping[Any, OpCounts]):
    """Keys ``decode(codes)`` in code order, values ``cols`` record by record.

    The codes ascend, so a key is found by binary search on its code.
    """

    __slots__ = ("_codes", "_cols", "_decode", "_encode")

    def __init__(self, codes: np.ndarray, cols: Columns, decode: Decode, encode: Encode) -> None:
        self._codes, self._cols = codes, cols
        self._decode, self._encode = decode, encode

    @property
    def codes(self) -> np.ndarray:
        """The int64 key codes, in mapping order."""
        return self._codes

    @property
    def columns(self) -> Columns:
        """The counts, one record per code."""
        return self._cols

    def _position(self, key: Any) -> int | None:
        code = self._encode(key)
        if code is None:
            return None
        i = int(np.searchsorted(self._codes, code))
        return i if i < len(self._codes) and int(self._codes[i]) == code else None

    def __getitem__(self, key: Any) -> OpCounts:
        i = self._position(key)
        if i is None:
            raise KeyError(key)
        return self._cols.row(i)

    def __contains__(self, key: object) -> bool:
        try:
            return self._position(key) is not None
        except (TypeError, ValueError):
            return False

    def __iter__(self) -> Iterator[Any]:
        for lo in range(0, len(self._codes), _CHUNK):
            yield from self._decode(self._codes[lo : lo + _CHUNK])

    def __len__(self) -> int:
        return len(self._codes)

    def values(self) -> Any:
        """The counts in key order (built lazily)."""
        return _Values(self)

    def items(self) -> Any:
        """(key, counts) pairs in key order (built lazily)."""
        return _Items(self)

    def __repr__(self) -> str:
        return f"{{{', '.join(f'{k!r}: {v!r}' for k, v in self.items())}}}"


class _Values:
    __slots__ = ("_view",)

    def __init__(self, view: CodedView) -> None:
        self._view = view

    def __iter__(self) -> Iterator[OpCounts]:
        return self._view.columns.records()

    def __len__(self) -> int:
        return len(self._view)


class _Items:
    __slots__ = ("_view",)

    def __init__(self, view: CodedView) -> None:
        self._view = view

    def __iter__(self) -> Iterator[tuple[Any, OpCounts]]:
        return zip(iter(self._view), self._view.columns.records(), strict=True)

    def __len__(self) -> int:
        return len(self._view)


__all__ = ["CodedView", "Decode", "Encode"]
