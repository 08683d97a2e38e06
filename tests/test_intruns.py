"""Integer arrays as runs of arithmetic progressions (placement.json's encoding)."""

from __future__ import annotations

import numpy as np
import pytest

from sad_deploy.errors import ArtifactError
from sad_deploy.partition.intruns import pack_ints, unpack_ints


@pytest.mark.parametrize(
    "array",
    [
        np.zeros(0, dtype=np.int64),
        np.array([7]),
        np.array([3, 9]),
        np.arange(1000),
        np.repeat(np.arange(5), 128),  # a chip index per core
        np.tile(np.arange(128), 7),  # an on-chip index per core
        np.concatenate([np.arange(50), [1000], np.arange(7, 107, 2), [-4, -4]]),
        np.stack([np.arange(300) % 16, np.arange(300) // 16, np.zeros(300, dtype=int)], 1),
        np.zeros((0, 3), dtype=np.int64),
    ],
)
def test_round_trip_is_exact(array: np.ndarray) -> None:
    got = unpack_ints(pack_ints(array), "test")
    assert got.dtype == np.int64 and got.shape == array.shape
    assert np.array_equal(got, array)


def test_random_arrays_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(500):
        n = int(rng.integers(0, 60))
        steps = rng.choice([0, 1, 1, 1, 5, -3], size=n)
        array = np.cumsum(steps) if rng.random() < 0.5 else rng.integers(-3, 3, size=n)
        assert np.array_equal(unpack_ints(pack_ints(array), "test"), array)


def test_runs_are_short_and_values_are_kept_when_runs_would_not_be() -> None:
    packed = pack_ints(np.repeat(np.arange(5), 128))
    # each chip's constant run absorbs the jump from the previous chip: 5 runs
    assert packed["runs"] == [v for c in range(5) for v in (c, 0, 128)]
    noise = np.random.default_rng(1).integers(0, 1000, size=200)
    assert pack_ints(noise) == {"shape": [200], "values": noise.tolist()}


def test_damaged_data_raise_artifact_errors() -> None:
    with pytest.raises(ArtifactError, match="cores of g: 3 values for shape \\[4\\]"):
        unpack_ints({"shape": [4], "values": [1, 2, 3]}, "cores of g")
    with pytest.raises(ArtifactError, match="neither 'runs' nor 'values'"):
        unpack_ints({"shape": [4]}, "cores of g")
