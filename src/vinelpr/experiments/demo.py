"""``vinelpr demo``: the main job on the embedded default, a simulated vineyard.

The demo generates a dataset in the TEMPO-VINE export layout (with the vineyard
simulator when it is installed, otherwise with the small deterministic fixture
generator), loads it back through the same loader real data uses, and prints the
dataset summary. Its resolved configuration is saved in the run folder.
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
    echo("")
    echo(f"resolved configuration: {run_dir / 'config.yaml'}")
    return run_dir
