"""Wall time and peak memory of SAD forward + planning at the official config, B=1, 2 threads.

Compares against the official implementation's reference points on this machine class (random
weights: forward 77.5 s, planning 13.9 s, peak RSS 11.9 / 14.7 GiB) and against the dense
convolution bound: the model's conv/linear MACs at the best conv throughput torch reaches here,
measured in the same run. The encoder's first stage runs 2 images at a time
(``--first-stage-chunk``), which bounds peak memory and keeps every value. With ``--check`` it
also runs the encoder in the official op order (every T copy through the first conv, all images
at once, the first stage unchunked) and checks the outputs are identical.

Run: ``.venv/bin/python bench/forward.py [--check]``; ends with one ``RESULT`` line.
"""

from __future__ import annotations

import argparse
import importlib.util
import resource
import sys
import time
from pathlib import Path

import torch
from torch import nn

from sad_deploy.data.synthetic import SceneConfig, SyntheticDataset, collate
from sad_deploy.sad import SAD, SADConfig, build_model, load_checkpoint
from sad_deploy.sad.neurons import reset_neurons

OFFICIAL_FORWARD_S, OFFICIAL_PLANNING_S, OFFICIAL_PEAK_GIB = 77.5, 13.9, 14.7
REPO = Path(__file__).resolve().parents[1]


def _rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def _reference_weights(model: SAD) -> str:
    """Load the bundle's synthetic official weights when shared/ is there (realistic rates)."""
    for shared in (REPO.parent / "shared", Path("/work/shared")):
        gen = shared / "reference" / "sadweights.py"
        if gen.is_file():
            spec = importlib.util.spec_from_file_location("sadweights", gen)
            assert spec is not None and spec.loader is not None
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            keys = str(shared / "reference" / "sad_official_state_dict.json")
            load_checkpoint(model, mod.make_state_dict(keys, seed=1), strict=False)
            return "sadweights seed 1"
    return "random init"


def _count_macs(model: nn.Module, run: callable) -> int:  # type: ignore[valid-type]
    total = 0

    def hook(m: nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        nonlocal total
        if isinstance(m, nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1] * m.in_channels // m.groups
            total += out.numel() * k
        elif isinstance(m, nn.Linear):
            total += out.numel() * m.in_features

    handles = [
        m.register_forward_hook(hook)
        for m in model.modules()
        if isinstance(m, nn.Conv2d | nn.Linear)
    ]
    try:
        run()
    finally:
        for h in handles:
            h.remove()
    return total


def _conv_throughput() -> float:
    """Best MAC/s of torch's conv on the model's two largest layer shapes (stem and SEW trunk)."""
    best = 0.0
    for cin, cout, hw, n in ((192, 768, (28, 60), 72), (70, 384, (200, 200), 9)):
        conv = nn.Conv2d(cin, cout, 3, padding=1, bias=False)
        x = torch.randn(n, cin, *hw)
        with torch.no_grad():
            conv(x)
            start = time.perf_counter()
            y = conv(x)
            dt = time.perf_counter() - start
        best = max(best, y.numel() * cin * 9 / dt)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="verify against the official op order")
    parser.add_argument(
        "--encoder-chunk",
        type=int,
        default=None,
        help="images per encoder call (default: all at once, the official arithmetic)",
    )
    parser.add_argument(
        "--first-stage-chunk",
        default="2",
        help="images per pass through the encoder's first stage ('none': all; values unchanged)",
    )
    args = parser.parse_args()
    torch.set_num_threads(2)
    cfg = SADConfig.load("official")
    model = build_model(cfg)
    model.encoder_chunk = args.encoder_chunk
    stage1 = None if args.first_stage_chunk == "none" else int(args.first_stage_chunk)
    model.encoder.first_stage_chunk = stage1
    weights = _reference_weights(model)
    sample = collate([SyntheticDataset(SceneConfig.for_model(cfg), 1, seed=0)[0]])
    inputs = (
        sample["image"],
        sample["intrinsics"],
        sample["extrinsics"],
        sample["future_egomotion"],
    )
    base_rss = _rss_gib()
    with torch.no_grad():
        start = time.perf_counter()
        out = model(*inputs)
        forward_s = time.perf_counter() - start
        s = cfg.time_receptive_field
        occupancy = (out["segmentation"].argmax(2) | out["pedestrian"].argmax(2))[:, s:].bool()
        plan_args = (
            out["cam_front"],
            sample["sample_trajectory"][:, :, 1:],
            sample["gt_trajectory"][:, 1:],
            out["costvolume"][:, s:],
            occupancy,
            out["hdmap"],
            list(sample["command"]),
            sample["target_point"],
            sample["future_egomotion"][:, :s],
        )
        start = time.perf_counter()
        _, final = model.planning(*plan_args)
        planning_s = time.perf_counter() - start
    peak = _rss_gib()
    total = forward_s + planning_s
    with torch.no_grad():
        macs = _count_macs(model, lambda: model(*inputs))
    throughput = _conv_throughput()
    bound = macs / throughput
    identical = "unchecked"
    if args.check:
        identical = str(_check_official_order(model, sample["image"], out))
    ratio = total / (OFFICIAL_FORWARD_S + OFFICIAL_PLANNING_S)
    print(
        f"weights: {weights}; encoder chunk {args.encoder_chunk}; "
        f"RSS before the forward {base_rss:.2f} GiB"
    )
    print(
        f"forward {forward_s:.1f} s, planning {planning_s:.1f} s, total {total:.1f} s "
        f"({ratio:.2f}x the official {OFFICIAL_FORWARD_S + OFFICIAL_PLANNING_S:.1f} s)"
    )
    print(f"peak RSS {peak:.2f} GiB (official {OFFICIAL_PEAK_GIB} GiB)")
    print(
        f"conv/linear MACs {macs / 1e9:.1f} G at {throughput / 1e9:.1f} GMAC/s "
        f"-> dense bound {bound:.1f} s "
        f"(total / bound = {total / bound:.2f})"
    )
    print(f"final_traj {final[0].tolist()}")
    print(
        f"RESULT forward_s={forward_s:.2f} planning_s={planning_s:.2f} total_s={total:.2f} "
        f"ratio_vs_official={ratio:.3f} peak_rss_gib={peak:.2f} dense_bound_s={bound:.2f} "
        f"ratio_vs_dense_bound={total / bound:.3f} identical_to_official_order={identical} "
        f"encoder_chunk={args.encoder_chunk} first_stage_chunk={stage1}"
    )


def _check_official_order(model: SAD, image: torch.Tensor, out: dict) -> bool:
    """Encoder in the official order (T copies through every stage, all images in one batch)."""
    reset_neurons(model)
    b, s, n = image.shape[:3]
    x = image[:, :s].reshape(b * s * n, *image.shape[3:])
    with torch.no_grad():
        feats, depth = model.encoder.forward_seq(
            x.unsqueeze(0).repeat(model.encoder.repeat_t, 1, 1, 1, 1)
        )
    same_depth = torch.equal(depth.view(b, s, n, *depth.shape[1:]), out["depth_prediction"])
    same_front = torch.equal(feats.view(b, s, n, *feats.shape[1:])[:, -1, 1], out["cam_front"])
    return same_depth and same_front


if __name__ == "__main__":
    sys.exit(main())
