"""The spec table of a quantized graph: what every core-side node computes, in integers.

Units. Every core-side value is an int64 tensor. Spikes are 0/1. A real core-side value of
neuron group G (its dendrite: synapse outputs and glue) holds ``X / fold`` in units of
``v_unit`` (one LSB of G's membrane), where X is the float value and fold = tau for a
decay-input LIF, 1 for Heaviside: value_real ~= int * v_unit * fold. A LIFMembrane holds V in
units of v_unit. ``GroupSpec.fold`` and ``GroupSpec.v_unit`` give the factors.

Boundary. A core node input that is not an int64 value of the same group is converted by a
`Conversion` (host float -> integer, or a spike / membrane of another group):

    q = clamp(round_half_even(x_real / scale), qmin, qmax) * multiplier

where x_real is the float value, or int * unit for an integer value of another group; when
that unit equals ``scale`` exactly (bitwise) the integer passes unchanged (no float trip), and
a spike (0/1) with scale 1 passes as itself. Division and rounding are done in float64.
A core value read by a host node becomes float: spikes cast to the node's dtype, membranes
int * v_unit in float64 then cast to float32.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

from sad_deploy.ir.graph import Graph
from sad_deploy.quant.numerics import Numerics
from sad_deploy.quant.weights import ErrorStats

InputKind = Literal["spike", "graded"]


@dataclass(frozen=True, slots=True)
class Conversion:
    """Integer form of one node input from outside its group (module docstring formula)."""

    scale: float
    qmin: int
    qmax: int
    multiplier: int = 1
    source: Literal["spike", "real", "membrane"] = "real"


@dataclass(frozen=True, slots=True)
class SynapseSpec:
    """A Conv2d/Linear on cores.

    Integer semantics (per time step, T folded into the batch):

        acc = int_conv2d / int_linear(x_q, w_int)            exact int64
        out = align_input(acc, exponents, act_shift) + bias   (exponent per tensor or per
              output channel; bias = mantissa << exponent, broadcast over output channel)

    ``out`` is in the group's units: W_real * input_scale / fold ~= w_int * 2^e * weight_scale.
    """

    node: str
    group: str
    weight: str  # name of the int param in QuantizedGraph.graph.params
    bias: str | None  # name of the int64 effective-bias param (mantissa << exponent), or None
    exponents: tuple[int, ...]  # one (per tensor) or one per output channel
    weight_scale: float  # sigma of the group
    input_kind: InputKind
    input_scale: float  # real value of one input LSB (1 for spikes)
    weight_bits: int
    weight_error: ErrorStats
    bias_error: ErrorStats | None

    @property
    def per_channel(self) -> bool:
        """Whether each output channel has its own exponent."""
        return len(self.exponents) > 1


@dataclass(frozen=True, slots=True)
class NeuronSpec:
    """An LIF, LIFMembrane or Heaviside on cores.

    LIF / LIFMembrane (quant.lif.int_lif_step per step, v_0 = 0 or the converted v0 input):

        u = fit_I(x);  h = fit_V(trunc(v (2^decay_bits - dv) / 2^decay_bits) + u)
        s = 1[h >= v_th_int];  v = h (1 - s)

    Heaviside: u = fit_I(x); s = 1[u >= v_th_int]; no state (v_th_int = ceil(threshold / v_unit),
    on chip (vth_mantissa << shift) + 1 - b with a compartment bias b >= 0 for a strict
    comparator). LIFMembrane returns v after the last step, int64 in units of v_unit.
    """

    node: str
    group: str
    kind: Literal["LIF", "LIFMembrane", "Heaviside"]
    tau: float
    v_threshold: float
    du: int
    dv: int
    vth_mantissa: int
    v_th_int: int
    v_unit: float
    fold: float  # the 1/fold input scale folded into the weights (tau, or 1)
    threshold_error: float
    tau_error: float


@dataclass(frozen=True, slots=True)
class GlueSpec:
    """A linear dendrite op on cores (Add, Sub, Concat, Slice, Pad, Cast, Affine) on int64.

    Add/Sub/Concat/Slice: the integer op. Pad: zero padding (value / (fold v_unit) rounded, must
    be 0 today). Cast: identity. Affine: x * int(scale) + offset_int.
    """

    node: str
    group: str
    offset_int: int = 0


@dataclass(frozen=True, slots=True)
class GroupSpec:
    """One neuron group's integer format."""

    name: str
    nodes: tuple[str, ...]  # neuron node, owned synapses/glue, membrane read-outs
    v_unit: float
    weight_scale: float
    fold: float
    n: int  # weight_scale = base * 2^-n
    needed_voltage_bits: int  # from calibration: bits max |v| needs (sign included)


@dataclass(frozen=True, slots=True)
class CalibrationStats:
    """Per real value: max |x| and min x over the calibration inputs (float graph)."""

    absmax: Mapping[str, float]
    minimum: Mapping[str, float]
    samples: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "absmax", MappingProxyType(dict(self.absmax)))
        object.__setattr__(self, "minimum", MappingProxyType(dict(self.minimum)))


NodeSpec = SynapseSpec | NeuronSpec | GlueSpec


@dataclass(frozen=True, slots=True, eq=False)
class QuantizedGraph:
    """A graph quantized for one profile.

    ``graph``: the BN-folded graph, core synapses reading int params (``<node>.qweight`` int8,
    int16 or int32; ``<node>.qbias`` int64); identical to the input for float numerics.
    ``specs``: node -> spec for every core-side node (absent = host, float). ``conversions``:
    (node, input index) -> Conversion for each core input from outside the node's group.
    ``host_groups``: neuron groups kept on the host (real input, no graded spikes).
    """

    graph: Graph
    numerics: Numerics
    profile: str
    specs: Mapping[str, NodeSpec]
    groups: Mapping[str, GroupSpec]
    conversions: Mapping[tuple[str, int], Conversion]
    host_groups: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("specs", "groups", "conversions"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

    @property
    def is_identity(self) -> bool:
        """True for float numerics: nothing was quantized."""
        return not self.specs

    def on_core(self, node: str) -> bool:
        """Whether ``node`` runs in integer arithmetic on cores."""
        return node in self.specs
