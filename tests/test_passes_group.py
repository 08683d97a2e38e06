"""``group_neurons``: the neuron-group annotation, its checks, and the partitioner reading it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from sad_deploy.errors import GraphError
from sad_deploy.hwprofile import load_profile
from sad_deploy.ir import Graph, format_graph, load, save, verify
from sad_deploy.ir.examples import conv_bn_lif_graph, every_op_graph
from sad_deploy.partition import find_groups, partition
from sad_deploy.partition.intervals import BACKWARD
from sad_deploy.partition.synthetic import sad_shaped_graph
from sad_deploy.passes import DEFAULT_PIPELINE, group_neurons, run_passes
from sad_deploy.passes.group_neurons import GLUE, is_grouped


def _groups(graph: Graph) -> dict[str, str]:
    return {n.name: n.group for n in graph if n.group}


def _regroup(graph: Graph, **groups: str) -> Graph:
    """``graph`` with the named nodes' annotations replaced (no checks)."""
    nodes = tuple(
        dataclasses.replace(n, group=groups[n.name]) if n.name in groups else n for n in graph
    )
    return graph.evolve(nodes=nodes)


def test_conv_bn_lif_is_one_group_and_the_input_stays_outside() -> None:
    graph = group_neurons(conv_bn_lif_graph())
    assert _groups(graph) == {"conv1": "lif1", "bn1": "lif1", "lif1": "lif1"}
    verify(graph)
    assert "%bn1 = BatchNorm(" in format_graph(graph) and " @%lif1\n" in format_graph(graph)


def test_annotation_matches_the_groups_and_is_idempotent() -> None:
    graph = every_op_graph()
    grouped = group_neurons(graph)
    assert group_neurons(grouped) is grouped
    assert not is_grouped(graph) and is_grouped(grouped)
    found = find_groups(grouped)
    members = {m: g.name for g in found.groups for m in (g.name, *g.owned)}
    assert members == _groups(grouped)
    assert found.membrane_owner == {"mem1": "lif1"}
    # An ungrouped graph is grouped by the same pass first: the same groups either way.
    assert find_groups(graph) == found


def test_pipeline_ends_grouped_and_verified() -> None:
    assert DEFAULT_PIPELINE[-1] is group_neurons
    after = run_passes(every_op_graph())
    assert is_grouped(after) and after == group_neurons(after)


def test_groups_survive_save_and_load(tmp_path: Path) -> None:
    graph = run_passes(every_op_graph())
    back = load(save(graph, tmp_path / "g"))
    assert back == graph and _groups(back) == _groups(graph)
    assert format_graph(back) == format_graph(graph)


def test_find_groups_reads_the_annotation_rather_than_recomputing() -> None:
    graph = group_neurons(conv_bn_lif_graph())
    # Take conv1 and bn1 out of the group: a valid annotation (a host-computed current).
    hosted = _regroup(graph, conv1="", bn1="")
    verify(hosted)
    (group,) = find_groups(hosted).groups
    assert [(t.kind, t.value) for t in group.terms] == [("host", "bn1")]
    assert group.owned == ()


def test_verify_rejects_inconsistent_annotations() -> None:
    graph = group_neurons(conv_bn_lif_graph())
    with pytest.raises(GraphError, match="outside its group"):
        verify(_regroup(graph, bn1=""))  # conv1 would feed a node outside its group
    with pytest.raises(GraphError, match="not a LIF/Heaviside"):
        verify(_regroup(graph, conv1="x"))  # a graph input heads no group
    with pytest.raises(GraphError, match="not a LIF/Heaviside"):
        verify(_regroup(graph, lif1=""))  # members name a head that is not its own group


def test_folding_after_grouping_keeps_the_annotation_valid() -> None:
    from sad_deploy.passes import fold_batchnorm

    graph = group_neurons(conv_bn_lif_graph())
    folded = fold_batchnorm(graph)
    verify(folded)
    assert _groups(folded) == {"conv1": "lif1", "lif1": "lif1"}
    assert find_groups(folded) == find_groups(group_neurons(folded))


def test_glue_has_backward_interval_maps() -> None:
    from sad_deploy.partition import mapper

    assert mapper.GLUE is GLUE  # the partitioner routes spikes through the pass's own glue list
    assert set(GLUE) <= set(BACKWARD)


def test_partition_of_a_grouped_graph_is_that_of_the_ungrouped_one() -> None:
    graph = sad_shaped_graph(scale=0.05, width=0.1, images=1)
    profile = load_profile("loihi2")
    plain = partition(graph, profile, strategy="sequential")
    grouped = partition(group_neurons(graph), profile, strategy="sequential")
    assert grouped.node_group == plain.node_group and grouped.host_nodes == plain.host_nodes
    assert [(s.group, s.tile) for s in grouped.slices] == [(s.group, s.tile) for s in plain.slices]
