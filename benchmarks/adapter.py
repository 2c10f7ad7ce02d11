"""GeoProp's parameter and latency overhead over the Vanilla baseline, side by side in one run.

Parameters: encoders alone, and whole policies (encoder + Diffusion Policy's ConditionalUnet1D
at its original size, down dims 256/512/1024, conditioned on the encoder's flat vector for an
observation horizon of 2, 7-D actions). The paper reports +3.0% (ResNet-18) and +2.3% (ViT-B).
Latency: encoder forward (images + joint history -> tokens, FK and projection included), 224x224,
horizon 1, torch.inference_mode, median of interleaved repeats; target <= 10% over Vanilla.

    .venv/bin/python benchmarks/adapter.py [--vit-latency vit_tiny_patch16_224] [--batches 1 64]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import interleaved_median_seconds, print_table  # noqa: E402

from geoprop_fk.camera import Camera  # noqa: E402
from geoprop_fk.kinematics import RobotModel  # noqa: E402
from geoprop_fk.nn import EncoderSettings, build_encoder  # noqa: E402
from geoprop_fk.policy import ConditionalUnet1D  # noqa: E402

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"
OBS_HORIZON = 2
ACTION_DIM = 7


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vit-params", default="vit_base_patch16_224")
    parser.add_argument("--vit-latency", default="vit_tiny_patch16_224")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    robot = RobotModel.from_spec("panda")
    camera = Camera.from_file(CALIB).for_policy_input(224)

    rows = []
    for backbone, d_model in [("resnet18", 128), (args.vit_params, 128), ("resnet18", 256), (args.vit_params, 256)]:
        counts = {}
        for name in ("vanilla", "geoprop"):
            enc = build_encoder(name, robot, camera, settings=EncoderSettings(backbone=backbone, d_model=d_model))
            unet = ConditionalUnet1D(ACTION_DIM, enc.flat_dim(OBS_HORIZON))
            counts[name] = (n_params(enc), n_params(unet))
            del enc, unet
        (ev, uv), (eg, ug) = counts["vanilla"], counts["geoprop"]
        rows.append(
            [
                backbone,
                str(d_model),
                f"{ev / 1e6:.2f}M",
                f"{eg / 1e6:.2f}M",
                f"{(eg - ev) / ev * 100:+.2f}%",
                f"{(ev + uv) / 1e6:.2f}M",
                f"{(eg + ug) / 1e6:.2f}M",
                f"{(eg + ug - ev - uv) / (ev + uv) * 100:+.2f}%",
                f"{(eg + uv - ev - uv) / (ev + uv) * 100:+.2f}%",
            ]
        )
    print(f"Parameters (policy = encoder + ConditionalUnet1D(256, 512, 1024), obs horizon {OBS_HORIZON})")
    print_table(
        [
            "backbone",
            "D",
            "Vanilla enc",
            "GeoProp enc",
            "enc overhead",
            "Vanilla policy",
            "GeoProp policy",
            "policy overhead",
            "policy overhead, same UNet",
        ],
        rows,
    )

    lat_rows = []
    for backbone in ("resnet18", args.vit_latency):
        encs = {
            name: build_encoder(name, robot, camera, settings=EncoderSettings(backbone=backbone)).eval()
            for name in ("vanilla", "geoprop")
        }
        for batch in args.batches:
            gen = torch.Generator().manual_seed(0)
            imgs = torch.randn(batch, 3, 224, 224, generator=gen)
            q = robot.home() + 0.05 * torch.randn(batch, 4, robot.num_joints, generator=gen)
            reps = 31 if batch == 1 else 7
            with torch.inference_mode():
                res = interleaved_median_seconds(
                    {name: (lambda enc=enc: enc(imgs, q)) for name, enc in encs.items()}, reps
                )
            lat_rows.append(
                [
                    backbone,
                    str(batch),
                    f"{res['vanilla'] * 1e3:.1f}",
                    f"{res['geoprop'] * 1e3:.1f}",
                    f"{(res['geoprop'] / res['vanilla'] - 1) * 100:+.1f}%",
                ]
            )
    print(f"\nEncoder forward latency, 224x224, torch threads={args.threads}, ms (median)")
    print_table(["backbone", "batch", "Vanilla ms", "GeoProp ms", "overhead"], lat_rows)


if __name__ == "__main__":
    main()
