"""Vectorised per-core counting (``executor.split`` / ``executor.tiles``) against the element-wise
reference it replaced: per-element core maps, per-core sums, conv events per tile, routing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from sad_deploy.counts import CountAccumulator, OpCounts
from sad_deploy.executor import run
from sad_deploy.executor import split as split_mod
from sad_deploy.executor.counting import events_per_output
from sad_deploy.executor.placed import PlacedSites
from sad_deploy.executor.routing import flat_product, tile_masks, walk_masks
from sad_deploy.executor.split import ConvTileEvents, Splitter, flat_index
from sad_deploy.hwprofile import load_profile
from sad_deploy.ir import LIF, Add, Conv2d, Graph, GraphBuilder, TensorMeta
from sad_deploy.partition import Placement, SliceTable, find_groups, partition
from sad_deploy.partition.intervals import view4
from tests.test_executor_helpers import split_conv_graph, two_layer_graph
from tests.test_partition_split import small_fanin

SIZE = 16
PROFILES = ("spinnaker2", "truenorth", "loihi2")


def _two_paths_graph() -> Graph:
    """x -> conv -> LIF -> (conv a + conv b) -> LIF: one group with two core terms on lif1."""
    rng = np.random.default_rng(3)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, SIZE, SIZE), "float32", "real", 3))
    for name, shape in (("c1.w", (6, 2, 3, 3)), ("ca.w", (6, 6, 3, 3)), ("cb.w", (6, 6, 1, 1))):
        b.param(name, (rng.standard_normal(shape) * 0.5).astype(np.float32))
    s1 = b.add("lif1", LIF(), [b.add("c1", Conv2d(weight="c1.w", padding=(1, 1)), [x])])
    ca = b.add("ca", Conv2d(weight="ca.w", stride=(2, 2), padding=(1, 1)), [s1])
    cb = b.add("cb", Conv2d(weight="cb.w", stride=(2, 2)), [s1])
    b.output("spikes", b.add("lif2", LIF(), [b.add("sum", Add(), [ca, cb])]))
    return b.build()


def _shared_cores(placement: Placement, group: str) -> Placement:
    """The placement with two tiles of ``group`` on one core (a core holding two slices)."""
    slices = []
    assert len(placement.table(group).cores) > 1
    for t in placement.slices:
        if t.group == group and len(t.cores) > 1:
            cores = t.cores.copy()
            cores[1] = cores[0]
            t = SliceTable(t.group, t.view, t.tile, t.grid, cores)
        slices.append(t)
    return dataclasses.replace(placement, slices=tuple(slices))


def _cases() -> list[tuple[str, Graph, Placement]]:
    two = two_layer_graph(size=SIZE)
    out = [(p, two, partition(two, load_profile(p))) for p in PROFILES]
    paths = _two_paths_graph()
    out.append(("two-paths", paths, partition(paths, load_profile("spinnaker2"))))
    shared = _shared_cores(partition(two, load_profile("truenorth")), "lif3")
    out.append(("shared-cores", two, shared))
    split = split_conv_graph()
    out.append(("input-channel-split", split, partition(split, small_fanin("loihi2-kapoho-point"))))
    return out


CASES = _cases()


@pytest.fixture(params=CASES, ids=[c[0] for c in CASES])
def case(request: pytest.FixtureRequest) -> tuple[Graph, Placement, PlacedSites]:
    _, graph, placement = request.param
    return graph, placement, PlacedSites(graph, placement, load_profile(placement.profile))


def _ref_element_cores(graph: Graph, placement: Placement, node: str) -> np.ndarray | None:
    """The old map: the last tile (flat order) whose walked masks hold the element, else 0."""
    tables = {t.group: t for t in placement.slices}
    group = placement.node_group.get(node)
    if group not in tables:
        return None
    table = tables[group]
    shape = graph.meta(node).shape
    view = view4(shape)
    assert view is not None
    if node == group:
        idx = [np.arange(n) for n in view]
        idx[0] = np.minimum(idx[0], table.view[0] - 1)
        coords = [i // t for i, t in zip(idx, table.tile, strict=True)]
        flat = np.ravel_multi_index(np.ix_(*coords), table.grid)
        return table.cores[flat.reshape(-1)]
    term = next((t for t in find_groups(graph).by_name()[group].terms if t.value == node), None)
    if term is None:
        return None
    out = np.full(graph.meta(node).numel, int(table.cores[0]), dtype=np.int64)
    for flat, core in enumerate(table.cores.tolist()):
        masks = walk_masks(graph, term.path, tile_masks(table, flat, graph.meta(group).shape))
        out[flat_product(masks)] = core
    return out


def _placed_nodes(graph: Graph, sites: PlacedSites) -> list[tuple[str, Splitter]]:
    found = [(n.name, sites.splitter(n.name)) for n in graph.nodes]
    return [(n, s) for n, s in found if s is not None]


def test_element_cores_and_sums_equal_the_element_wise_reference(
    case: tuple[Graph, Placement, PlacedSites],
) -> None:
    graph, placement, sites = case
    rng = np.random.default_rng(0)
    for node, split in _placed_nodes(graph, sites):
        ref = _ref_element_cores(graph, placement, node)
        assert ref is not None
        assert np.array_equal(sites.tables[placement.node_group[node]].cores[flat_index(split)],
                              ref), node  # fmt: skip
        x = torch.from_numpy(rng.integers(0, 7, size=(2, len(ref)))).to(torch.float32)
        want = np.stack([np.bincount(np.searchsorted(split.cores, ref), weights=x[t].numpy(),
                                     minlength=len(split.cores)) for t in range(2)])  # fmt: skip
        assert np.array_equal(split.sums(x, max_value=6), want.astype(np.int64)), node
        assert np.array_equal(split.sizes, np.bincount(np.searchsorted(split.cores, ref))), node


@pytest.mark.parametrize("slice_bytes", [split_mod.TILE_SLICE_BYTES, 1])
def test_conv_events_per_tile_equal_a_split_per_output_count(
    case: tuple[Graph, Placement, PlacedSites], slice_bytes: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Also with one sample per slice (``slice_bytes`` 1), the path of official-size layers."""
    monkeypatch.setattr(split_mod, "TILE_SLICE_BYTES", slice_bytes)
    graph, _, sites = case
    params = {k: torch.as_tensor(np.asarray(v)) for k, v in graph.params.items()}
    gen = torch.Generator().manual_seed(1)
    for node, split in _placed_nodes(graph, sites):
        op = graph.node(node).op
        if not isinstance(op, Conv2d) or split.missing:
            continue
        in_shape = graph.meta(graph.node(node).inputs[0]).shape
        x = (torch.rand((2, *in_shape), generator=gen) < 0.3).to(torch.float32)
        counter = ConvTileEvents(op, params[op.weight], in_shape, split)
        got = split.to_cores(counter.tiles(x))
        want = split.sums(events_per_output(op, params, x), max_value=10**6)
        assert np.array_equal(got, want), node


def _ref_routing(
    graph: Graph, placement: Placement, sites: PlacedSites, src: str, fired: np.ndarray
) -> dict[tuple[int, int], OpCounts]:
    """The old table: unique (neuron, destination core) pairs, costs per pair, per step."""
    tables = {t.group: t for t in placement.slices}
    pairs = []
    for g in find_groups(graph).by_name().values():
        if g.name not in tables:
            continue
        table = tables[g.name]
        for term in g.terms:
            if term.kind != "core" or term.value != src:
                continue
            for k in range(table.parts):  # a split group: part k holds its channel range
                keep = {op: (b[k], b[k + 1]) for op, b in table.splits}
                if k and not any(s.node in keep for s in term.path):
                    continue  # direct terms reach the soma part only
                for flat in range(len(table.cores)):
                    masks = tile_masks(table, flat, graph.meta(g.name).shape)
                    idx = flat_product(walk_masks(graph, term.path, masks, keep))
                    core = table.part_core(flat, k)
                    pairs.append(np.stack([idx, np.full_like(idx, core)], axis=1))
    if not pairs:
        return {}
    neuron, dest = np.unique(np.concatenate(pairs), axis=0).T
    src_core = _ref_element_cores(graph, placement, src)
    assert src_core is not None
    costs = _ref_costs(placement, src_core[neuron], dest)
    out: dict[tuple[int, int], dict[str, int]] = {}
    for t in range(fired.shape[0]):
        for i in np.flatnonzero(fired[t][neuron]).tolist():
            a, b = int(src_core[neuron[i]]), int(dest[i])
            cell = out.setdefault((a, t), {})
            for k, v in (("packets", 1), *((k, int(c[i])) for k, c in costs.items())):
                cell[k] = cell.get(k, 0) + v
            got = out.setdefault((b, t), {})
            got["packets_in"] = got.get("packets_in", 0) + 1
    return {k: OpCounts(**v) for k, v in out.items()}


def _ref_costs(placement: Placement, src: np.ndarray, dst: np.ndarray) -> dict[str, np.ndarray]:
    """Per-pair costs, one pair at a time (the profile's own tile and chip functions)."""
    profile = load_profile(placement.profile)
    pos = placement.positions
    at = {int(c): i for i, c in enumerate(pos.core.tolist())}
    names = ("intra_tile_packets", "hops_ew", "hops_ns", "chip_crossings")
    out = {k: np.zeros(len(src), dtype=np.int64) for k in names}
    for i, (a, b) in enumerate(zip(src.tolist(), dst.tolist(), strict=True)):
        ia, ib = at[a], at[b]
        same_chip = pos.chip[ia] == pos.chip[ib]
        tile = (lambda c: c) if profile.is_unconstrained else profile.core_tile
        intra = bool(same_chip and tile(int(pos.local[ia])) == tile(int(pos.local[ib])))
        d = np.abs(pos.xyz[ia] - pos.xyz[ib]) if profile.chip.mesh.topology == "mesh2d" else [0, 0]
        out["intra_tile_packets"][i] = intra
        out["hops_ew"][i] = 0 if intra else d[0]
        out["hops_ns"][i] = 0 if intra else d[1]
        if not same_chip:
            out["chip_crossings"][i] = max(
                profile.chip_hops(int(pos.chip[ia]), int(pos.chip[ib])), 1
            )
    return out


def test_routing_equals_the_pair_wise_reference(
    case: tuple[Graph, Placement, PlacedSites],
) -> None:
    graph, placement, sites = case
    rng = np.random.default_rng(2)
    checked = 0
    for node in graph.nodes:
        router = sites.router(node.name)
        if router is None:
            continue
        fired = rng.random((3, graph.meta(node.name).numel)) < 0.4
        acc = CountAccumulator()
        router.add(acc, node.name, 0, torch.from_numpy(fired))
        got = {(c, s): v for (_, c, s), v in acc.freeze().cells.items()}
        want = _ref_routing(graph, placement, sites, node.name, fired)
        assert got == want, node.name
        checked += int(bool(want))
    assert checked > 0


def test_explicit_cases_take_the_explicit_path() -> None:
    by_id = {c[0]: c for c in CASES}
    _, graph, placement = by_id["two-paths"]
    group = find_groups(graph).by_name()["lif2"]
    assert sum(t.kind == "core" and t.value == "lif1" for t in group.terms) == 2
    for name in ("two-paths", "shared-cores"):
        _, graph, placement = by_id[name]
        sites = PlacedSites(graph, placement, load_profile(placement.profile))
        routers = [sites.router(n.name) for n in graph.nodes]
        assert any(r is not None and r.exp is not None for r in routers), name


def test_backends_agree_per_cell_with_shared_cores() -> None:
    _, graph, placement = {c[0]: c for c in CASES}["shared-cores"]
    x = torch.randn(3, 1, 2, SIZE, SIZE, generator=torch.Generator().manual_seed(0)) * 2
    dense = run(graph, {"x": x}, placement)
    event = run(graph, {"x": x}, placement, backend="event")
    assert dense.counts.cells == event.counts.cells
    assert dense.total.packets == dense.total.packets_in > 0
