"""The sparse engine of another commit against this checkout's, in one process.

The development machine's speed moves up to 2x from hour to hour, and separate runs do
not resolve changes of a few per cent. This script loads the baseline commit's
``vinelpr`` package next to this checkout's (extracted with ``git archive`` into a
temporary directory and renamed ``vinelpr_baseline``), builds the MinkUNeXt-VINE-shaped
network of ``bench_sparse.py`` with the same weights in both, and times one call of each
alternately, round after round (the order flips every round), on the same 10k-voxel
cloud, glibc's malloc keeping freed memory as the ``vinelpr`` command runs. It prints
per phase the medians and minima of both, the median of the per-round ratios (this
checkout / baseline) and their spread, and whether both give the same outputs bit for
bit (the same arithmetic) or how far they differ.

With ``--scans PRESET`` it times instead the full-size MinkUNeXt-VINE as the
``Localizer`` runs it (BatchNorm folded, inference mode, weights packed where oneDNN
computes the products; one ``ModelDescriber`` call per scan, its preprocessing untimed)
on the fused Livox + Velodyne pairs of a dataset the simulator writes with that preset:
a new scan every round, as on a robot, both engines with the same weights on the same
scan.

    python benchmarks/bench_engine_ab.py --baseline HEAD~1
    python benchmarks/bench_engine_ab.py --baseline 670dde9 --rounds 60 --phases fwd2,fb
    python benchmarks/bench_engine_ab.py --scans demo --rounds 200 --phases fwd12,fwd2
"""

from __future__ import annotations

import argparse
import importlib
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from io import BytesIO
from pathlib import Path
from types import ModuleType

import numpy as np
import torch

from bench_common import add_malloc_option, apply_malloc_option, malloc_setting

ROOT = Path(__file__).resolve().parents[1]
BASELINE_PACKAGE = "vinelpr_baseline"
#: phase -> (torch threads, product workers, backward?)
PHASES = {"fwd2": (2, 1, False), "fwd12": (1, 2, False), "fb": (2, 1, True)}
_IMPORT = re.compile(r"\bvinelpr(?=[.\s])")


def extract_baseline(commit: str, into: Path) -> None:
    """``src/vinelpr`` and ``benchmarks/bench_sparse.py`` of ``commit`` under ``into``,
    the package renamed :data:`BASELINE_PACKAGE` (its imports rewritten)."""
    try:
        archive = subprocess.run(
            [
                "git",
                "-C",
                str(ROOT),
                "archive",
                commit,
                "src/vinelpr",
                "benchmarks/bench_sparse.py",
            ],
            check=True,
            capture_output=True,
        ).stdout
    except subprocess.CalledProcessError as error:
        raise SystemExit(f"git archive {commit}: {error.stderr.decode().strip()}") from None
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    (into / "src" / "vinelpr").rename(into / BASELINE_PACKAGE)
    (into / "benchmarks" / "bench_sparse.py").rename(into / "bench_sparse_baseline.py")
    for path in [*(into / BASELINE_PACKAGE).rglob("*.py"), into / "bench_sparse_baseline.py"]:
        text = path.read_text()
        path.write_text(_IMPORT.sub(BASELINE_PACKAGE, text))


def load_benches(baseline_dir: Path) -> tuple[ModuleType, ModuleType]:
    """(baseline's bench_sparse, this checkout's), each importing its own package."""
    sys.path.insert(0, str(baseline_dir))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    baseline = importlib.import_module("bench_sparse_baseline")
    current = importlib.import_module("bench_sparse")
    for module, name in ((baseline, "baseline"), (current, "this checkout")):
        if not hasattr(module, "MinkUNeXtVineShape") or not hasattr(module, "configure"):
            raise SystemExit(f"the {name}'s bench_sparse.py has no MinkUNeXtVineShape/configure")
    return baseline, current


def runner(
    bench: ModuleType, net: torch.nn.Module, coords: torch.Tensor, phase: str
) -> Callable[[], torch.Tensor]:
    """One timed call of ``phase``; returns the output (forward) or a gradient (backward)."""
    threads, workers, backward = PHASES[phase]
    ones = torch.ones(coords.shape[0], 1)

    def run() -> torch.Tensor:
        bench.configure(threads, workers)
        if backward:
            net.train()
            net.zero_grad(set_to_none=True)
            out = net(bench.SparseTensor(coords, ones))
            out.sum().backward()
            return next(p.grad for p in net.parameters() if p.grad is not None)
        net.eval()
        with torch.no_grad():
            return net(bench.SparseTensor(coords, ones))

    return run


def fused_scans(preset: str, count: int) -> list[np.ndarray]:
    """Up to ``count`` fused (K, 4) clouds of the pairs of a simulated ``preset`` dataset,
    fused as the ``Localizer`` fuses a query (this checkout's fusion)."""
    from bench_localize import dataset_pairs
    from vinelpr.config import FusionConfig
    from vinelpr.localize.localizer import fuse_query
    from vinelpr.sim import simulate

    with tempfile.TemporaryDirectory(prefix="vinelpr-ab-scans-") as folder:
        simulate(preset=preset, seed=0, out=folder, workers=1, progress=False)
        pairs, extrinsic = dataset_pairs(folder, count)
    fusion = FusionConfig()
    return [fuse_query(livox, velodyne, extrinsic, fusion) for livox, velodyne in pairs]


def scan_describer(package: str, state: dict[str, torch.Tensor]) -> tuple[object, Callable]:
    """``package``'s full-size MinkUNeXt-VINE with the weights ``state``, prepared as its
    ``Localizer`` prepares it: (a one-scan ModelDescriber, its preprocessing)."""
    models = importlib.import_module(f"{package}.models")
    fold = importlib.import_module(f"{package}.models.fold")
    backbone = importlib.import_module(f"{package}.preprocess.backbone")
    model = models.build_model("minkunext_vine")
    model.load_state_dict(state)
    model, _ = fold.fold_batchnorm(model.eval())
    pack = getattr(importlib.import_module(f"{package}.sparse"), "pack_conv_weights", None)
    if pack is not None:
        pack(model)
    describer = models.ModelDescriber(model, batch_size=1)
    return describer, lambda cloud: backbone.preprocess_cloud(cloud, describer.input_config)


def scans_ab(benches: dict[str, ModuleType], args: argparse.Namespace, phases: list[str]) -> None:
    """The ``--scans`` comparison (see the module docstring)."""
    from vinelpr.models import build_model

    distinct = fused_scans(args.scans, args.rounds + 4)
    clouds = [distinct[i % len(distinct)] for i in range(args.rounds + 4)]
    torch.manual_seed(0)
    state = build_model("minkunext_vine").state_dict()
    described = {
        "baseline": scan_describer(BASELINE_PACKAGE, state),
        "this": scan_describer("vinelpr", state),
    }
    print(
        f"full-size MinkUNeXt-VINE as the Localizer runs it, on {len(distinct)} distinct fused "
        f"'{args.scans}' scans, a new one every round (then again from the first), the first "
        "4 rounds untimed"
    )
    for phase in phases:
        threads, workers, backward = PHASES[phase]
        if backward:
            print(f"  {phase:<5} skipped: --scans times forwards only")
            continue
        times: dict[str, list[float]] = {name: [] for name in described}
        same, differs = True, 0.0
        for r, cloud in enumerate(clouds):
            outputs = {}
            for name in ("baseline", "this") if r % 2 else ("this", "baseline"):
                describer, preprocess = described[name]
                inputs = [preprocess(cloud)]
                benches[name].configure(threads, workers)
                t0 = time.perf_counter()
                outputs[name] = describer.describe_inputs(inputs)
                if r >= 4:
                    times[name].append(1e3 * (time.perf_counter() - t0))
            same = same and bool((outputs["this"] == outputs["baseline"]).all())
            differs = max(differs, float(abs(outputs["this"] - outputs["baseline"]).max()))
        report(phase, times, same, differs)


def report(phase: str, times: dict[str, list[float]], same: bool, differs: float) -> None:
    """One phase's line: medians, minima, the per-round ratio and the outputs' agreement."""
    ratios = [a / b for a, b in zip(times["this"], times["baseline"], strict=True)]
    print(
        f"  {phase:<5} baseline median {statistics.median(times['baseline']):6.1f} "
        f"min {min(times['baseline']):6.1f} | this median "
        f"{statistics.median(times['this']):6.1f} min {min(times['this']):6.1f} | "
        f"this/baseline {statistics.median(ratios):.3f}x (rounds {min(ratios):.2f}-"
        f"{max(ratios):.2f}x) | outputs "
        + ("bit-identical" if same else f"differ by up to {differs:.2e}")
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--baseline", default="HEAD~1", help="commit to compare against")
    parser.add_argument("--rounds", type=int, default=40, help="timed rounds per phase")
    parser.add_argument("--phases", default="fwd2,fwd12,fb", help=f"of {', '.join(PHASES)}")
    parser.add_argument(
        "--scans",
        metavar="PRESET",
        help="the full-size model as the Localizer runs it, on new fused scans of this "
        "simulator preset (tiny, demo), instead of the shape network on one cloud",
    )
    add_malloc_option(parser)
    args = parser.parse_args(argv)
    phases = args.phases.split(",")
    unknown = [p for p in phases if p not in PHASES]
    if unknown or args.rounds < 1:
        parser.error(f"unknown phases {unknown}" if unknown else "--rounds must be >= 1")
    if args.scans:
        from vinelpr.sim.presets import PRESETS

        if args.scans not in PRESETS:
            parser.error(
                f"--scans: unknown simulator preset {args.scans!r}; one of {sorted(PRESETS)}"
            )
    kept = apply_malloc_option(args.default_malloc)
    with tempfile.TemporaryDirectory(prefix="vinelpr-ab-") as tmp:
        extract_baseline(args.baseline, Path(tmp))
        baseline, current = load_benches(Path(tmp))
        print(
            f"torch {torch.__version__}, {torch.get_num_threads()} threads available; baseline "
            f"{args.baseline} against this checkout; {args.rounds} rounds per phase, one call "
            "of each per round, the order flipped every round; times in ms; " + malloc_setting(kept)
        )
        if args.scans:
            scans_ab({"baseline": baseline, "this": current}, args, phases)
            return 0
        coords = current.vineyard_coords(current.NETWORK_VOXELS, 0.6, current.vineyard_points())
        nets = {}
        for name, bench in (("baseline", baseline), ("this", current)):
            torch.manual_seed(0)
            nets[name] = (bench, bench.MinkUNeXtVineShape())
        print(
            f"MinkUNeXt-VINE-shaped network on {coords.shape[0]} voxels, kernel maps built "
            "inside every call"
        )
        for phase in phases:
            runs = {name: runner(bench, net, coords, phase) for name, (bench, net) in nets.items()}
            outputs = {name: run() for name, run in runs.items()}  # warm-up
            outputs = {name: run() for name, run in runs.items()}
            times: dict[str, list[float]] = {name: [] for name in runs}
            for r in range(args.rounds):
                for name in ("baseline", "this") if r % 2 else ("this", "baseline"):
                    t0 = time.perf_counter()
                    runs[name]()
                    times[name].append(1e3 * (time.perf_counter() - t0))
            same = torch.equal(outputs["this"], outputs["baseline"])
            differs = float((outputs["this"] - outputs["baseline"]).abs().max())
            report(phase, times, same, differs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
