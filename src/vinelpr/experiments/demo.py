"""``vinelpr demo``: the main job on the embedded default, a simulated vineyard.

The demo simulates the ``demo`` preset in the TEMPO-VINE export layout, loads it
back through the same loader real data uses, prints the dataset summary, fuses
every Livox/Velodyne scan pair into the ``fused`` pseudo-sensor (with one picture
per stage) and prints the fusion statistics. Its resolved configuration is saved in
the run folder; a second run reuses the dataset and the fused scans.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from vinelpr.config import VinelprConfig, save_config

Echo = Callable[[str], None]


def _generate_dataset(root: Path, seed: int, echo: Echo) -> str:
    """Write the demo dataset under ``root``; return how it was made."""
    try:
        from vinelpr.sim import simulate
    except ImportError:
        simulate = None
    if simulate is not None:
        echo(f"simulating the demo vineyard into {root} ...")
        simulate(preset="demo", seed=seed, out=root, workers=2)
        return "simulated (demo preset)"
    from vinelpr.datasets.fixture import make_fixture_dataset

    echo(f"writing the generated fixture dataset into {root} ...")
    make_fixture_dataset(root, seed=seed)
    return "generated fixture"


def run_demo(
    config: VinelprConfig,
    data_root: Path | None = None,
    echo: Echo = print,
) -> Path:
    """Run the demo and return its run folder (which holds ``config.yaml``)."""
    from vinelpr.datasets import format_summary, load_dataset, summarize

    run_dir = config.run.run_dir
    save_config(config, run_dir / "config.yaml")
    if data_root is None:
        data_root = run_dir / "data"
        marker = data_root / ".complete"
        if marker.is_file():
            echo(f"reusing the dataset in {data_root}")
        else:
            origin = _generate_dataset(data_root, config.run.seed, echo)
            marker.write_text(origin + "\n")
    manifest, report = load_dataset(
        data_root, layout=config.data.layout, return_report=True, warn=False
    )
    echo("")
    echo(format_summary(summarize(manifest, report)))
    if {"livox", "velodyne"} <= set(manifest.unique("sensor").tolist()):
        from vinelpr.fusion.dataset import fuse_dataset

        echo("")
        echo("heterogeneous early fusion (Livox < split range, Velodyne beyond):")
        fuse_dataset(
            data_root, None, config.fusion, workers=config.run.threads, pictures=True, echo=echo
        )
        echo(f"fused-cloud pictures: {data_root}/fusion_<stage>.png")
    echo("")
    echo(f"resolved configuration: {run_dir / 'config.yaml'}")
    return run_dir
