"""How far one rounding travels: per-layer spike flips of the float model under weight noise.

    .venv/bin/python scripts/spike_chaos.py --weights models/tiny/weights.safetensors --rel 1e-6

Every conv / linear weight is multiplied by (1 + rel * N(0, 1)) (one fixed noise seed), the
perturbed and the clean float model run on the shipped sample scene, and every spiking unit's
outputs (LIF and Heaviside, all steps) are compared. A rel of 1e-6 is a few ulps: any BN fold,
other runtime or summation order perturbs at least that much, so the printed flips are a floor
for what such a change does to this network. Prints one row per spiking module, then
``RESULT total_flips=... max_layer_flips=... worst_layer=...``.
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from sad_deploy.data.synthetic import collate, load_scene
from sad_deploy.sad import build_model, load_checkpoint
from sad_deploy.sad.neurons import LIF, Heaviside
from sad_deploy.train.schedule import forward_batch

Record = dict[str, list[torch.Tensor]]


def perturb(model: nn.Module, rel: float, seed: int) -> None:
    """Multiply every weight matrix / kernel by (1 + rel * noise), in place."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in model.parameters():
            if param.dim() > 1:
                param.mul_(1.0 + rel * torch.randn(param.shape, generator=gen))


def spikes_of(model: nn.Module, scene: str) -> Record:
    """Every spiking module's outputs on the scene, in call order."""
    record: Record = {}
    for name, module in model.named_modules():
        if isinstance(module, (LIF, Heaviside)):
            module.register_forward_hook(
                # a copy: inference paths reuse spike buffers in place later in the forward
                lambda _m, _i, out, name=name: record.setdefault(name, []).append(out.clone())
            )
    with torch.no_grad():
        forward_batch(model, collate([load_scene(scene)]))  # type: ignore[arg-type]
    return record


def main() -> None:
    """Parse the arguments, run clean and perturbed, print the per-layer flips."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="models/tiny/weights.safetensors")
    parser.add_argument("--scene", default="models/tiny/sample_scene.safetensors")
    parser.add_argument("--rel", type=float, default=1e-6)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = []
    for noisy in (False, True):
        model = build_model("tiny")
        load_checkpoint(model, args.weights)
        model.eval()
        if noisy:
            perturb(model, args.rel, args.seed)
        runs.append(spikes_of(model, args.scene))
    flipped = total = 0
    worst = ("", 0.0)
    for name, clean in runs[0].items():
        a = torch.cat([t.flatten() for t in clean])
        b = torch.cat([t.flatten() for t in runs[1][name]])
        n_flip = int((a != b).sum())
        flipped, total = flipped + n_flip, total + a.numel()
        frac = n_flip / a.numel()
        worst = max(worst, (name, frac), key=lambda w: w[1])
        print(f"{frac:9.5f}  rate {float(a.mean()):5.3f}  {a.numel():9d}  {name}")
    print(
        f"RESULT total_flips={flipped / total:.3e} max_layer_flips={worst[1]:.3e} "
        f"worst_layer={worst[0]}"
    )


if __name__ == "__main__":
    main()
