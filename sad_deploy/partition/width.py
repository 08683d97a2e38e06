"""How wide a partial sum of an input-channel split gets, and whether graded spikes carry it.

Part k of a split tile sends the soma, every step and per neuron, the sum of its share of the
neuron's synaptic inputs: sum over the group's synapse ops of w * x over the connections
whose input channel it holds. The sum travels in weight-mantissa units (the parts of one op
share its weight exponent, so the soma applies it once) and must arrive exactly, so its
worst case has to fit the chip's signed graded-spike payload:

    |partial| <= sum_ops channels_k(op) * taps(op) * w_max * x_max(op)

with channels_k the op's input channels on part k (per channel group), taps the kernel
area (1 for a linear op), w_max = 2^(weight_bits - 1) - 1 for signed weights (2^weight_bits
- 1 unsigned) and x_max = 1 for a spike input, 2^graded_bits - 1 for a real (graded) input.
The sum needs bit_length(bound) + 1 bits (sign included).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sad_deploy.errors import PartitionError
from sad_deploy.hwprofile import HardwareProfile
from sad_deploy.ir import Conv2d, Graph


@dataclass(frozen=True, slots=True)
class PartialSumFormat:
    """The graded payload that carries partial sums; ``bits`` None: not limited (float)."""

    bits: int | None
    weight_max: int = 1
    graded_max: int = 1


def partial_sum_format(profile: HardwareProfile) -> PartialSumFormat:
    """The partial-sum limits of a profile (no limit on float or unconstrained chips)."""
    num = profile.numerics
    if num.format != "fixed" or profile.is_unconstrained or num.weight_bits is None:
        return PartialSumFormat(None)
    wb, gb = int(num.weight_bits.v), int(num.graded_spike_bits.v)
    w_max = (1 << (wb - 1)) - 1 if num.weight_signed else (1 << wb) - 1
    return PartialSumFormat(gb, max(w_max, 1), max((1 << gb) - 1, 1))


@dataclass(frozen=True, slots=True)
class OpShare:
    """One synapse op of a split group: its taps per input channel and whether x is graded."""

    name: str
    taps: int
    graded: bool


def op_share(graph: Graph, op_name: str) -> OpShare:
    """The taps and input kind of synapse op ``op_name``."""
    node = graph.node(op_name)
    shape = graph.params[node.op.weight].shape  # type: ignore[attr-defined]
    taps = int(shape[2] * shape[3]) if isinstance(node.op, Conv2d) else 1
    return OpShare(op_name, taps, graph.meta(node.inputs[0]).kind != "spike")


def bound_bits(bound: int) -> int:
    """Signed bits that hold every integer in [-bound, bound]."""
    return bound.bit_length() + 1


def part_bound(shares: Sequence[OpShare], channels: Sequence[int], fmt: PartialSumFormat) -> int:
    """The largest |partial sum| of one part holding ``channels[i]`` channels of op i."""
    return sum(
        c * s.taps * fmt.weight_max * (fmt.graded_max if s.graded else 1)
        for s, c in zip(shares, channels, strict=True)
    )


def split_bits(
    graph: Graph, ops: Sequence[str], per_op: Sequence[int], parts: int, fmt: PartialSumFormat
) -> int:
    """Bits of the widest part's partial sum when each op's channels go into ``parts``."""
    shares = [op_share(graph, o) for o in ops]
    widest = [-(-c // parts) for c in per_op]
    return bound_bits(part_bound(shares, widest, fmt))


def fits_width(bits: int, fmt: PartialSumFormat) -> bool:
    """Whether a partial sum of ``bits`` fits the graded payload."""
    return fmt.bits is None or bits <= fmt.bits


def too_wide(
    layer: str, where: str, bits: int, parts: int, fmt: PartialSumFormat, profile: str
) -> PartitionError:
    """The error for a group whose every feasible split has too wide partial sums."""
    return PartitionError(
        f"layer {layer} (neurons {where}) needs {bits}-bit partial sums even split into "
        f"{parts} parts by input channels (a single neuron does not fit one core), but "
        f"{profile} graded spikes carry {fmt.bits} bits; use fewer weight bits "
        "(numerics.weight_bits) or narrower graded "
        "inputs, cut the layer's input channels or kernel (a grouped conv) so fewer parts "
        "fit a core, or pick a profile with wider graded spikes (numerics.graded_spike_bits)"
    )
