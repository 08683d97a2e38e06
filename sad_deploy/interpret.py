"""The reference interpreter: run an IR graph with the torch kernels of ``sad_deploy.kernels``.

Layout: a value with ``meta.steps == T > 1`` is passed in and returned as ``(T, *meta.shape)``;
an untimed value (steps 1) as ``meta.shape`` exactly. Inside, every value is held uniformly as
``(T, *meta.shape)`` (T = 1 for untimed values) so kernels never special-case time. Neuron state
is explicit in the kernels; parameters are used read-only. Values are freed after their last
reader, so graphs of the full model run within the model's own memory.

Every node's result is checked against its stored meta (shape, steps, dtype): a mismatch is a
kernel bug and raises ``ExecutionError`` naming the node.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass
from typing import Literal, TypeAlias

import numpy as np
import torch

from sad_deploy.errors import ExecutionError, SadDeployError
from sad_deploy.ir.graph import Graph, Node
from sad_deploy.ir.ops_base import Op
from sad_deploy.ir.tensor import Array, Kind, TensorMeta
from sad_deploy.kernels import KERNELS, TORCH_DTYPES, Kernel, kernel_for

Record: TypeAlias = Collection[str] | Literal["all"]
"""Value names to return besides the outputs (under ``"%" + name``), or "all" of them."""

__all__ = [
    "OutputComparison",
    "Record",
    "TensorDiff",
    "compare_outputs",
    "evaluate",
    "from_held",
    "interpret",
    "params_as_tensors",
    "run_node",
    "to_held",
]


def to_held(value: Array, meta: TensorMeta, where: str) -> torch.Tensor:
    """An external value (steps 1: ``shape``; else ``(T, *shape)``) held as ``(T, *shape)``."""
    x = torch.from_numpy(np.array(value)) if isinstance(value, np.ndarray) else value
    if not isinstance(x, torch.Tensor):
        raise ExecutionError(f"{where}: got a {type(value).__name__}; pass a tensor or array")
    want = meta.shape if meta.steps == 1 else (meta.steps, *meta.shape)
    if tuple(x.shape) != want:
        raise ExecutionError(
            f"{where}: got shape {list(x.shape)}, expected {list(want)} "
            + (
                "(per-step shape; untimed values have no time axis)"
                if meta.steps == 1
                else f"(time axis of {meta.steps} steps first)"
            )
        )
    if x.dtype != TORCH_DTYPES[meta.dtype]:
        raise ExecutionError(f"{where}: got dtype {x.dtype}, expected {meta.dtype}; cast it")
    return x.unsqueeze(0) if meta.steps == 1 else x


def from_held(x: torch.Tensor, meta: TensorMeta) -> torch.Tensor:
    """A held ``(T, *shape)`` tensor in the external layout (time axis dropped when T is 1)."""
    return x[0] if meta.steps == 1 else x


def params_as_tensors(graph: Graph) -> dict[str, torch.Tensor]:
    """The graph's parameters as torch tensors (numpy arrays are copied only if read-only)."""
    out: dict[str, torch.Tensor] = {}
    for name, value in graph.params.items():
        if isinstance(value, torch.Tensor):
            out[name] = value.detach()
        else:
            array = value if value.flags.writeable else value.copy()
            out[name] = torch.from_numpy(np.ascontiguousarray(array))
    return out


def recorded_names(graph: Graph, record: Record) -> set[str]:
    """The value names a ``record=`` argument selects (raises for names not in the graph)."""
    names = {n.name for n in graph.nodes} | {i.name for i in graph.inputs}
    if record == "all":
        return names
    if isinstance(record, str):  # one name, not a collection of characters
        record = (record,)
    unknown = sorted(set(record) - names)
    if unknown:
        raise ExecutionError(
            f"record names {unknown} are not values of the graph; pick names from format_graph"
        )
    return set(record)


def last_reads(graph: Graph, keep: set[str]) -> dict[int, list[str]]:
    """Node index -> values whose last reader it is (never the kept ones)."""
    last: dict[str, int] = {}
    for i, node in enumerate(graph.nodes):
        for name in node.inputs:
            last[name] = i
    drops: dict[int, list[str]] = {}
    for name, i in last.items():
        if name not in keep:
            drops.setdefault(i, []).append(name)
    return drops


def run_node(
    node: Node,
    ins: tuple[torch.Tensor, ...],
    params: Mapping[str, torch.Tensor],
    kernels: Mapping[type[Op], Kernel] = KERNELS,
) -> torch.Tensor:
    """Run one node on held ``(T, *shape)`` inputs; checks the result against ``node.meta``."""
    kernel = kernel_for(node, kernels)
    try:
        out = kernel(node.op, ins, params)
    except SadDeployError as exc:
        raise type(exc)(f"{node.where()}: {exc}") from exc
    except (RuntimeError, ValueError, IndexError, TypeError) as exc:
        raise ExecutionError(
            f"{node.where()}: {node.op.type_name} kernel failed on inputs "
            f"{[list(x.shape) for x in ins]}: {exc}"
        ) from exc
    meta = node.meta
    want = (meta.steps, *meta.shape)
    if tuple(out.shape) != want or out.dtype != TORCH_DTYPES[meta.dtype]:
        raise ExecutionError(
            f"{node.where()}: {node.op.type_name} kernel returned {list(out.shape)} {out.dtype} "
            f"but the node's meta says {list(want)} {meta.dtype}; the kernel is wrong"
        )
    return out


def interpret(
    graph: Graph,
    inputs: Mapping[str, Array],
    *,
    record: Record = (),
    kernels: Mapping[type[Op], Kernel] = KERNELS,
) -> dict[str, torch.Tensor]:
    """Run ``graph`` on ``inputs``; returns {output key: tensor} plus {"%name": tensor} recorded.

    Raises:
        ExecutionError: missing, extra or mis-shaped inputs; a kernel failure (names the node).
        UnsupportedOpError: an op type without a kernel (names op, node, source, supported).
    """
    missing = [i.name for i in graph.inputs if i.name not in inputs]
    extra = sorted(set(inputs) - {i.name for i in graph.inputs})
    if missing or extra:
        raise ExecutionError(
            f"graph inputs missing {missing}, unexpected {extra}; "
            f"pass exactly {[i.name for i in graph.inputs]}"
        )
    recorded = recorded_names(graph, record)
    clash = sorted(k for k in graph.outputs if k.startswith("%") and k[1:] in recorded)
    if clash:
        raise ExecutionError(f"output keys {clash} clash with recorded names; rename the outputs")
    keep = recorded | set(graph.outputs.values())
    drops = last_reads(graph, keep)
    values = {
        i.name: to_held(inputs[i.name], i.meta, f"graph input %{i.name}") for i in graph.inputs
    }
    params = params_as_tensors(graph)
    with torch.no_grad():
        for index, node in enumerate(graph.nodes):
            ins = tuple(values[v] for v in node.inputs)
            values[node.name] = run_node(node, ins, params, kernels)
            for name in drops.get(index, ()):
                values.pop(name, None)
    result = {key: from_held(values[v], graph.meta(v)) for key, v in graph.outputs.items()}
    result.update({f"%{n}": from_held(values[n], graph.meta(n)) for n in sorted(recorded)})
    return result


@dataclass(frozen=True, slots=True)
class TensorDiff:
    """How one value differs between two runs.

    ``flips`` counts differing elements of a spike tensor (0 for real ones);
    ``max_rel_error`` = max|a - b| / max(max|a|, max|b|), the error relative to the tensor's
    scale (0 when both are all zero).
    """

    key: str
    kind: Kind
    numel: int
    bitwise: bool
    flips: int
    max_abs_error: float
    max_rel_error: float

    @property
    def flip_fraction(self) -> float:
        """Fraction of spike elements that differ."""
        return self.flips / self.numel if self.numel else 0.0


@dataclass(frozen=True, slots=True)
class OutputComparison:
    """Per-value differences of two interpreter results (``compare_outputs``)."""

    diffs: tuple[TensorDiff, ...]
    only_in_one: tuple[str, ...]

    @property
    def identical(self) -> bool:
        """True when every compared value is bitwise equal."""
        return all(d.bitwise for d in self.diffs)

    @property
    def total_flips(self) -> int:
        """Spike flips summed over every compared spike value."""
        return sum(d.flips for d in self.diffs)

    @property
    def max_flip_fraction(self) -> float:
        """The largest per-value fraction of flipped spikes."""
        return max((d.flip_fraction for d in self.diffs if d.kind == "spike"), default=0.0)

    @property
    def max_rel_error(self) -> float:
        """The largest relative error over the real values."""
        return max((d.max_rel_error for d in self.diffs if d.kind == "real"), default=0.0)

    def __getitem__(self, key: str) -> TensorDiff:
        for d in self.diffs:
            if d.key == key:
                return d
        raise KeyError(f"{key!r} was not compared; compared: {[d.key for d in self.diffs]}")

    def format(self) -> str:
        """One line per value: key, kind, flips (spikes) or relative error (real)."""
        lines = []
        for d in self.diffs:
            detail = (
                f"flips {d.flips}/{d.numel} ({d.flip_fraction:.3%})"
                if d.kind == "spike"
                else f"max rel {d.max_rel_error:.3e} abs {d.max_abs_error:.3e}"
            )
            lines.append(f"{d.key}: {d.kind} {'identical' if d.bitwise else detail}")
        return "\n".join(lines)


def _kind_of(graph: Graph, key: str) -> Kind:
    name = graph.outputs.get(key, key.removeprefix("%"))
    return graph.meta(name).kind if name in graph else "real"


def _diff(key: str, kind: Kind, a: torch.Tensor, b: torch.Tensor) -> TensorDiff:
    if a.shape != b.shape:
        raise ExecutionError(
            f"compare_outputs: {key!r} has shapes {list(a.shape)} and {list(b.shape)}; "
            "compare results of graphs with the same outputs"
        )
    bitwise = a.dtype == b.dtype and bool(torch.equal(a, b))
    x, y = a.detach().double(), b.detach().double()
    err = (x - y).abs().nan_to_num(nan=0.0 if bitwise else float("inf"))
    max_abs = float(err.max()) if err.numel() else 0.0
    scale = max(float(x.abs().max()), float(y.abs().max())) if x.numel() else 0.0
    rel = 0.0 if max_abs == 0.0 else (max_abs / scale if scale > 0 else float("inf"))
    flips = int((x != y).sum()) if kind == "spike" else 0
    return TensorDiff(key, kind, a.numel(), bitwise, flips, max_abs, rel)


def compare_outputs(
    a: Mapping[str, torch.Tensor], b: Mapping[str, torch.Tensor], graph: Graph
) -> OutputComparison:
    """Compare two ``interpret`` results key by key (outputs and ``%name`` recordings).

    ``graph`` supplies each key's kind (spike or real); keys it does not know count as real.
    Spike values report flips, real values the max absolute and relative error.
    """
    common = [k for k in a if k in b]
    diffs = tuple(_diff(k, _kind_of(graph, k), a[k], b[k]) for k in common)
    only = tuple(sorted(set(a) ^ set(b)))
    return OutputComparison(diffs, only)


def evaluate(
    graph: Graph, inputs: Mapping[str, Array]
) -> Iterator[tuple[Node, tuple[torch.Tensor, ...], torch.Tensor]]:
    """Interpret ``graph`` node by node: (node, held inputs, held output), in graph order.

    Values are freed after their last reader (graph outputs are kept), so a consumer that keeps
    only what it needs runs within the interpreter's memory, and two graphs can be stepped side
    by side.
    """
    drops = last_reads(graph, set(graph.outputs.values()))
    values = {i.name: to_held(inputs[i.name], i.meta, f"input %{i.name}") for i in graph.inputs}
    params = params_as_tensors(graph)
    for index, node in enumerate(graph.nodes):
        ins = tuple(values[v] for v in node.inputs)
        with torch.no_grad():  # per node: a generator must not hold grad mode across yields
            out = run_node(node, ins, params)
        values[node.name] = out
        yield node, ins, out
        for name in drops.get(index, ()):
            values.pop(name, None)
