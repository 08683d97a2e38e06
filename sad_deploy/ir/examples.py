"""Small hand-built graphs for tests of every IR consumer (interpreter, executor, exporters).

``conv_bn_lif_graph()`` is the minimal spiking block; ``every_op_graph()`` uses every op type of
``ALL_OPS`` at least once, with small shapes, random parameters (seeded) and one output per
branch, so a kernel or exporter table can be checked for coverage on a graph that verifies.
"""

from __future__ import annotations

import numpy as np

from sad_deploy.ir.builder import GraphBuilder
from sad_deploy.ir.graph import Graph
from sad_deploy.ir.ops import (
    LIF,
    AdaptiveAvgPool2d,
    Add,
    Affine,
    ArgMax,
    AvgPool2d,
    BatchNorm,
    BEVSplat,
    Blend,
    Cast,
    Clamp,
    Concat,
    ConcatT,
    Constant,
    Conv2d,
    Div,
    EgoMotionPrior,
    EgoPoseChannels,
    Exp,
    Expand,
    Heaviside,
    LIFMembrane,
    Linear,
    Maximum,
    MaxPool2d,
    MeanT,
    Mul,
    OuterProduct,
    Pad,
    Permute,
    RepeatT,
    Reshape,
    Select,
    Slice,
    SliceT,
    Softmax,
    Sub,
    TemporalFusion,
    TimeFromAxis,
    TimeToAxis,
    TrajectoryCost,
    TrajectorySelect,
    Upsample,
)
from sad_deploy.ir.tensor import TensorMeta

_F32 = "float32"


def _randn(rng: np.random.Generator, *shape: int, scale: float = 0.5) -> np.ndarray:
    return (rng.standard_normal(shape) * scale).astype(np.float32)


def _batchnorm_params(b: GraphBuilder, rng: np.random.Generator, prefix: str, c: int) -> BatchNorm:
    b.param(f"{prefix}.weight", (1.0 + _randn(rng, c, scale=0.1)).astype(np.float32))
    b.param(f"{prefix}.bias", _randn(rng, c, scale=0.1))
    b.param(f"{prefix}.running_mean", _randn(rng, c, scale=0.1))
    b.param(f"{prefix}.running_var", (1.0 + rng.random(c)).astype(np.float32))
    return BatchNorm(
        running_mean=f"{prefix}.running_mean",
        running_var=f"{prefix}.running_var",
        weight=f"{prefix}.weight",
        bias=f"{prefix}.bias",
    )


def conv_bn_lif_graph(steps: int = 4, seed: int = 0) -> Graph:
    """x (1,2,6,6) x steps -> conv3x3 -> BN -> LIF -> conv3x3 -> add residual -> mean over T."""
    rng = np.random.default_rng(seed)
    b = GraphBuilder()
    x = b.input("x", TensorMeta((1, 2, 6, 6), _F32, "real", steps))
    b.param("conv1.weight", _randn(rng, 2, 2, 3, 3))
    b.param("conv1.bias", _randn(rng, 2, scale=0.1))
    b.param("conv2.weight", _randn(rng, 2, 2, 3, 3))
    conv1 = Conv2d(weight="conv1.weight", bias="conv1.bias", padding=(1, 1))
    h = b.add("conv1", conv1, [x], source="block.conv1 (model.py:10)")
    h = b.add("bn1", _batchnorm_params(b, rng, "bn1", 2), [h], source="block.bn1 (model.py:11)")
    s = b.add("lif1", LIF(), [h], source="block.lif1 (model.py:12)")
    conv2 = Conv2d(weight="conv2.weight", padding=(1, 1))
    h = b.add("conv2", conv2, [s], source="block.conv2 (model.py:13)")
    h = b.add("add", Add(), [x, h], source="block (model.py:14)")
    b.output("rate", b.add("mean", MeanT(), [h], source="block (model.py:15)"))
    return b.build()


def _snn_stage(b: GraphBuilder, rng: np.random.Generator) -> str:
    """Neuron, synapse, elementwise and pool ops on a 2-step tensor; returns (2,8,3,3) x1."""
    b.param("conv1.weight", _randn(rng, 4, 3, 3, 3))
    b.param("conv1.bias", _randn(rng, 4, scale=0.1))
    b.param("conv2.weight", _randn(rng, 4, 4, 3, 3))
    b.param("v0", np.full((2, 4, 8, 8), 0.25, np.float32))
    rep = b.add("rep", RepeatT(steps=2), ["image"])
    conv = Conv2d(weight="conv1.weight", bias="conv1.bias", padding=(1, 1))
    c1 = b.add("conv1", conv, [rep])
    bn = b.add("bn1", _batchnorm_params(b, rng, "bn1", 4), [c1])
    v0 = b.add("v0", Constant(value="v0"), [])
    lif = b.add("lif1", LIF(), [bn, v0])
    b.output("membrane", b.add("mem1", LIFMembrane(), [bn, v0]))
    c2 = b.add("conv2", Conv2d(weight="conv2.weight", stride=(2, 2), padding=(1, 1)), [lif])
    hv = b.add("hv", Heaviside(), [c2])
    mp = b.add("maxpool", MaxPool2d(kernel_size=(2, 2), stride=(2, 2)), [hv])
    up = b.add("up", Upsample(mode="nearest", scale=(2.0, 2.0)), [mp])
    conj = b.add("and", Mul(), [hv, up])
    disj = b.add("or", Maximum(), [hv, up])
    neg = b.add("not", Affine(scale=-1.0, offset=1.0), [conj])
    mix = b.add("blend", Blend(), [neg, conj, disj])
    total = b.add("add", Add(), [mix, c2])
    diff = b.add("sub", Sub(), [total, c2])
    ex = b.add("exp", Exp(), [b.add("clamp", Clamp(min=-5.0, max=5.0), [diff])])
    ratio = b.add("div", Div(), [total, ex])
    cat = b.add("cat", Concat(axis=1), [ratio, hv])
    pad = b.add("pad", Pad(widths=((0, 0), (0, 0), (1, 1), (1, 1))), [cat])
    pool = b.add("avgpool", AvgPool2d(kernel_size=(2, 2), stride=(2, 2)), [pad])
    _time_stage(b, lif)
    return b.add("mean", MeanT(), [pool])


def _time_stage(b: GraphBuilder, spikes: str) -> None:
    """Time-axis ops on a (2,4,8,8) x2 spike tensor."""
    joined = b.add("catT", ConcatT(), [spikes, spikes])
    cut = b.add("sliceT", SliceT(start=1, stop=3), [joined])
    frames = b.add("to_axis", TimeToAxis(axis=1), [cut])
    timed = b.add("from_axis", TimeFromAxis(axis=1), [frames])
    gap = b.add("gap", AdaptiveAvgPool2d(output_size=(1, 1)), [timed])
    wide = b.add("expand", Expand(shape=(2, 4, 3, 5)), [gap])
    b.output("pooled", b.add("bilinear", Upsample(mode="bilinear", size=(6, 10)), [wide]))


def _lift_stage(b: GraphBuilder, feats: str) -> str:
    """Depth softmax, outer product, splat, fusion and ego channels; returns (1,10,4,4)."""
    d = np.arange(2, 5, dtype=np.float32)
    u, v = np.meshgrid(np.linspace(0, 7, 3), np.linspace(0, 7, 3), indexing="xy")
    frustum = np.stack(np.broadcast_arrays(u[None] * 1.0, v[None] * 1.0, d[:, None, None]), -1)
    b.param("frustum", frustum.astype(np.float32))
    feat = b.add("feat", Slice(axis=1, start=0, stop=4), [feats])
    depth = b.add(
        "depth", Softmax(axis=1), [b.add("logits", Slice(axis=1, start=4, stop=7), [feats])]
    )
    lifted = b.add("outer", OuterProduct(axis=1), [feat, depth])
    bound = (-2.0, 2.0, 1.0)
    splat = BEVSplat(frustum="frustum", x_bound=bound, y_bound=bound, n_frames=1, n_cams=2)
    bev = b.add("splat", splat, [lifted, "intrinsics", "extrinsics", "egomotion"])
    fused = b.add("fuse", TemporalFusion(discount=0.5, axis=1), [bev])
    ego = b.add("ego", EgoPoseChannels(), [fused, "egomotion"])
    return b.add("present", Select(axis=1, index=0), [ego])


def _plan_stage(b: GraphBuilder, rng: np.random.Generator, bev: str) -> None:
    """Linear head, planning cost and selection, one spiking GRU-like update."""
    b.param("head.weight", _randn(rng, 3, 10))
    b.param("head.bias", _randn(rng, 3, scale=0.1))
    b.param("gru.weight", _randn(rng, 4, 4))
    chan_last = b.add("perm", Permute(dims=(0, 2, 3, 1)), [bev])
    head = b.add("head", Linear(weight="head.weight", bias="head.bias"), [chan_last])
    maps = b.add("maps", Permute(dims=(0, 3, 1, 2)), [head])
    volume = b.add("volume", Slice(axis=1, start=0, stop=2), [maps])
    occupancy = b.add("occupancy", Heaviside(), [volume])
    divider = b.add("divider", Select(axis=1, index=2), [maps])
    drivable = b.add("drivable", Cast(dtype="float32"), [b.add("argmax", ArgMax(axis=1), [maps])])
    cost = TrajectoryCost(x_bound=(-2.0, 2.0, 1.0), y_bound=(-2.0, 2.0, 1.0))
    ins = ["trajectories", volume, occupancy, divider, drivable, "target"]
    total = b.add("cost", cost, ins)
    prior = b.add("prior", EgoMotionPrior(weight=2.0), ["trajectories", "past_egomotion"])
    total = b.add("cost_prior", Add(), [total, prior])
    best = b.add("select", TrajectorySelect(), ["trajectories", total])
    b.output("plan", best)
    flat = b.add("flat", Reshape(shape=(1, 4)), [best])
    gate = b.add("gate", Heaviside(), [b.add("gru", Linear(weight="gru.weight"), [flat])])
    b.output("hidden", b.add("update", Blend(), [gate, "h0", flat]))


def every_op_graph(seed: int = 0) -> Graph:
    """A verified graph that uses every op type in ``ALL_OPS`` at least once."""
    rng = np.random.default_rng(seed)
    b = GraphBuilder()
    b.input("image", TensorMeta((2, 3, 8, 8), _F32, "real"))
    b.input("intrinsics", TensorMeta((1, 1, 2, 3, 3), _F32, "real"))
    b.input("extrinsics", TensorMeta((1, 1, 2, 4, 4), _F32, "real"))
    b.input("egomotion", TensorMeta((1, 1, 6), _F32, "real"))
    b.input("trajectories", TensorMeta((1, 5, 2, 2), _F32, "real"))
    b.input("target", TensorMeta((1, 2), _F32, "real"))
    b.input("past_egomotion", TensorMeta((1, 2, 6), _F32, "real"))
    b.input("h0", TensorMeta((1, 4), _F32, "real"))
    rates = _snn_stage(b, rng)
    b.output("rates", rates)
    _plan_stage(b, rng, _lift_stage(b, rates))
    return b.build()
