"""The messages of ``PartitionError``: what does not fit, where, by how much, and what helps."""

from __future__ import annotations

from collections.abc import Mapping

from sad_deploy.errors import PartitionError
from sad_deploy.partition.groups import NeuronGroup

RESOURCE_WORDS = {
    "neurons": "neurons",
    "syn_bits": "synapse memory",
    "fanin": "fan-in axons",
    "fanout": "fan-out edges",
    "dests": "destination cores",
}

HINTS = {
    "syn_bits": "enable weight sharing (core.conv_weight_sharing), store fewer bits per synapse "
    "(core.bits_per_synapse), or pick a profile with more synapse memory per core",
    "fanin": "cut the layer's input channels (a grouped conv), shrink its kernel, or pick a "
    "profile with a larger core.max_fanin_axons",
    "fanin_nograded": "splitting its input channels across cores needs graded spikes for the "
    "partial sums (numerics.graded_spike_bits > 0), which this chip lacks; cut the layer's "
    "input channels (a grouped conv), shrink its kernel, or pick a profile with a larger "
    "core.max_fanin_axons",
    "fanout": "tile its consumers more coarsely (fewer channel tiles) or pick a profile with a "
    "larger core.max_fanout_edges",
    "dests": "give each consumer fewer slices or pick a profile with a larger core.max_dest_cores",
    "neurons": "pick a profile with more neurons per core",
}


def human_bits(bits: float) -> str:
    """Bits as B/KB/MB (binary prefixes, as chip data sheets quote SRAM)."""
    n = bits / 8
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{n:.0f} B"
        n /= 1024
    return f"{n:.3g} GB"


def amount(resource: str, value: float) -> str:
    """A resource amount in words."""
    if resource == "syn_bits":
        return f"{human_bits(value)} of synapse memory"
    return f"{value:,.0f} {RESOURCE_WORDS[resource]}"


def no_fit(
    group: NeuronGroup,
    synapse_ops: list[str],
    bounds: Mapping[str, float],
    limits: Mapping[str, float],
    profile: str,
    graded: bool = True,
) -> PartitionError:
    """The error for a group of which not even one neuron fits a core (even split by inputs)."""
    bad = [r for r in RESOURCE_WORDS if bounds[r] > limits[r]]
    resource = bad[0] if bad else "neurons"
    layer = synapse_ops[0] if synapse_ops and resource in ("syn_bits", "fanin") else group.name
    where = f" (neurons {group.where()})" if layer != group.name else ""
    hint = HINTS["fanin_nograded" if resource == "fanin" and not graded else resource]
    return PartitionError(
        f"layer {layer}{where} needs {amount(resource, bounds[resource])} for a single neuron "
        f"but {profile} cores hold {amount(resource, limits[resource])}; {hint}"
    )


def too_many_chips(
    cores: int, chips: int, allowed: int, per_chip: int, profile: str, bound: bool = False,
    multiplexed: bool = False,
) -> PartitionError:  # fmt: skip
    """The error for a mapping (or its core lower bound) that needs more chips than allowed."""
    need = "at least " if bound else ""
    mux = (
        ""
        if multiplexed
        else "time-multiplex the batch axis (`--multiplex-batch`, multiplex_batch=True: the "
        "images run one after another, that stage's latency times the batch), "
    )
    return PartitionError(
        f"the model needs {need}{cores:,} cores ({chips:,} chips of {per_chip}) but the "
        f"{profile} system has at most {allowed:,} chips; {mux}enable weight sharing in the "
        "profile, or allow more chips (`--chips N`, chips=N)"
    )
