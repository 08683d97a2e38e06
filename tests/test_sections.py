"""Per-core report columns (``pipeline.sections``) against per-core reference loops."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sad_deploy.counts import CountTable
from sad_deploy.executor import run
from sad_deploy.hwprofile import HardwareProfile, load_profile
from sad_deploy.partition import Placement, partition
from sad_deploy.pipeline.sections import chip_use, core_table
from tests.test_executor_helpers import two_layer_graph
from tests.test_executor_tiles import _shared_cores

PROFILES = ("loihi2", "truenorth", "abstract-45nm")


def _reference(placement: Placement, profile: HardwareProfile, counts: CountTable
               ) -> dict[str, list[int]]:  # fmt: skip
    """The columns core by core, slice tile by slice tile."""
    neurons: dict[int, int] = {}
    slices: dict[int, int] = {}
    for table in placement.slices:
        for flat, core in enumerate(table.cores.tolist()):
            box = table.tile_box(flat)
            neurons[core] = neurons.get(core, 0) + int(np.prod([hi - lo for lo, hi in box]))
            slices[core] = slices.get(core, 0) + 1
    cores = placement.positions.core.tolist()
    local = placement.positions.local.tolist()
    xy = [(c, 0) if profile.is_unconstrained else profile.core_xy(c) for c in local]
    by_core = [counts.by_core.get(c) for c in cores]
    return {
        "core": cores,
        "tile_x": [p[0] for p in xy],
        "tile_y": [p[1] for p in xy],
        "neurons": [neurons.get(c, 0) for c in cores],
        "slices": [slices.get(c, 0) for c in cores],
        "packets": [0 if c is None else c.packets for c in by_core],
        "synaptic_events": [0 if c is None else c.ac + c.mac_effective for c in by_core],
    }


def _placed(name: str, shared: bool) -> tuple[Placement, HardwareProfile, CountTable]:
    graph = two_layer_graph(size=16)
    profile = load_profile(name)
    placement = partition(graph, profile)
    if shared:
        placement = _shared_cores(placement, "lif3")
    meta = graph.inputs[0].meta
    shape = (meta.steps, *meta.shape)
    x = torch.rand(shape, generator=torch.Generator().manual_seed(0))
    counts = run(graph, {graph.inputs[0].name: x}, placement=placement, profile=profile).counts
    return placement, profile, counts


CASES = [(p, False) for p in PROFILES] + [("truenorth", True)]  # True: a core holds 2 slices


@pytest.mark.parametrize(("name", "shared"), CASES)
def test_core_table_equals_the_per_core_loops(name: str, shared: bool) -> None:
    placement, profile, counts = _placed(name, shared)
    table = core_table(placement, profile, counts)
    want = _reference(placement, profile, counts)
    for column, values in want.items():
        assert getattr(table, column) == values, column
    assert sum(table.packets or []) == counts.total.packets > 0


@pytest.mark.parametrize("name", PROFILES)
def test_chip_use_counts_the_busiest_chips_tiles(name: str) -> None:
    placement, profile, _ = _placed(name, shared=False)
    tiles: dict[int, set[int]] = {}
    pos = placement.positions
    for chip, local in zip(pos.chip.tolist(), pos.local.tolist(), strict=True):
        tile = local if profile.is_unconstrained else profile.core_tile(local)
        tiles.setdefault(chip, set()).add(tile)
    use = chip_use(placement, profile)
    assert use.tiles_used == max(len(t) for t in tiles.values())
    assert use.chips_used == max(placement.chips_used, 1)
