"""CPU against CUDA: the full MinkUNeXt-VINE forward and backward on the same scans.

Builds the full-size model (27.9 M parameters) with fixed weights, runs a batch of
vineyard-like scans (the simulator's ``tiny`` preset, fused) through it on the CPU and on
``--device`` in train mode, backpropagates the same loss (the sum of squared
descriptors), and compares the descriptors and every parameter gradient with float32
tolerances. Also times the eval-mode forward on both devices. Exits 1 when a comparison
fails, 0 when all pass; without CUDA it says so and exits 0.

    python benchmarks/gpu_parity.py [--device cuda] [--scans 4] [--atol 1e-4] [--rtol 1e-3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time

import torch


def fused_scans(count: int) -> list:
    """``count`` fused scans of the simulator's tiny preset, as MinkUNeXt-VINE inputs."""
    from vinelpr.datasets import load_dataset
    from vinelpr.fusion.dataset import fuse_dataset
    from vinelpr.io import read_cloud
    from vinelpr.preprocess.backbone import ModelInputConfig, preprocess_cloud
    from vinelpr.sim import simulate

    with tempfile.TemporaryDirectory() as folder:
        simulate(preset="tiny", seed=0, out=folder, workers=1, progress=False)
        fuse_dataset(folder, progress=False)
        manifest = load_dataset(folder, warn=False).where(sensor="fused")
        step = max(1, len(manifest) // count)
        config = ModelInputConfig(kind="sparse")
        return [preprocess_cloud(read_cloud(p), config) for p in manifest.path[::step][:count]]


def run(model, batch, device: str) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Descriptors and parameter gradients of one train-mode forward + backward."""
    from vinelpr.models.batch import batch_to

    model.to(device).train()
    model.zero_grad(set_to_none=True)
    descriptors = model(batch_to(batch, device))["global"]
    descriptors.square().sum().backward()
    grads = [p.grad.detach().cpu() for p in model.parameters() if p.grad is not None]
    return descriptors.detach().cpu(), grads


def forward_ms(model, batch, device: str, repeats: int = 5) -> float:
    """Median ms of an eval-mode forward on ``device`` (synchronised)."""
    from vinelpr.models.batch import batch_to

    model.to(device).eval()
    moved = batch_to(batch, device)
    times = []
    with torch.inference_mode():
        for index in range(repeats + 1):
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            start = time.perf_counter()
            model(moved)
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if index:  # the first call warms up
                times.append(1e3 * (time.perf_counter() - start))
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--scans", type=int, default=4)
    parser.add_argument("--atol", type=float, default=1e-4)
    parser.add_argument("--rtol", type=float, default=1e-3)
    args = parser.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("CUDA is not available: CPU-vs-CUDA parity skipped")
        return 0
    from vinelpr.models import build_model, collate_inputs

    torch.manual_seed(0)
    model = build_model("minkunext_vine")
    batch = collate_inputs(fused_scans(args.scans))
    name = torch.cuda.get_device_name(0) if args.device.startswith("cuda") else args.device
    voxels = int(batch["sparse"].coords.shape[0]) if "sparse" in batch else 0
    print(f"MinkUNeXt-VINE, {args.scans} fused tiny scans ({voxels} voxels); cpu vs {name}")
    cpu_desc, cpu_grads = run(model, batch, "cpu")
    dev_desc, dev_grads = run(model, batch, args.device)
    failures = []
    pairs = [("descriptors", cpu_desc, dev_desc)]
    grads = zip(cpu_grads, dev_grads, strict=False)  # the counts are compared below
    pairs += [(f"gradient {i}", a, b) for i, (a, b) in enumerate(grads)]
    if len(cpu_grads) != len(dev_grads):
        failures.append(f"{len(cpu_grads)} gradients on the CPU, {len(dev_grads)} on the device")
    worst = 0.0
    for label, a, b in pairs:
        scale = float(a.abs().max()) or 1.0
        worst = max(worst, float((a - b).abs().max()) / scale)
        if not torch.allclose(a, b, atol=args.atol * scale, rtol=args.rtol):
            failures.append(f"{label}: max |diff| {float((a - b).abs().max()):.3g}")
    print(
        f"compared descriptors and {len(dev_grads)} gradients: worst |diff| / max|value| "
        f"{worst:.2e} (atol {args.atol:g} x max|value|, rtol {args.rtol:g})"
    )
    cpu_ms = forward_ms(model, batch, "cpu")
    dev_ms = forward_ms(model, batch, args.device)
    print(f"eval forward of the batch: cpu {cpu_ms:.1f} ms, {args.device} {dev_ms:.1f} ms")
    for failure in failures:
        print(f"MISMATCH {failure}")
    print("parity: " + ("FAILED" if failures else "ok"))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
