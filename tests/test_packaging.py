"""An installed vinelpr works outside the checkout: the wheel ships its experiments and
the training configurations they name.

The wheel is built from a copy of the sources and installed into a fresh virtual
environment that gets the dependencies (torch, numpy, ...) from this interpreter's
site-packages through a ``.pth`` file, without a network. A folder added by a ``.pth``
line does not have its own ``.pth`` files processed, so an editable install of the
checkout there is not picked up: the commands below run the installed copy.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGED = REPO / "src" / "vinelpr" / "configs"


def _run(command: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    done = subprocess.run(
        command, cwd=cwd, env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, f"{command}: {done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder of a virtual environment with the wheel of the checkout installed."""
    base = tmp_path_factory.mktemp("packaging")
    source = base / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    shutil.copytree(
        REPO / "src",
        source / "src",
        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"),
    )
    wheels = base / "wheels"
    pip = [
        sys.executable,
        "-m",
        "pip",
        "--disable-pip-version-check",
        "--no-input",
        "--no-cache-dir",
    ]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), "."], source)
    (wheel,) = wheels.glob("vinelpr-*.whl")

    env_dir = base / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    purelib = _run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base
    ).stdout.strip()
    ours = sysconfig.get_paths()
    deps = dict.fromkeys([ours["purelib"], ours["platlib"]])
    (Path(purelib) / "vinelpr-test-deps.pth").write_text("\n".join(deps) + "\n")
    _run([*pip, "--python", str(python), "install", "--no-deps", "--no-index", str(wheel)], base)
    return env_dir


def test_installed_package_is_the_wheel(installed: Path, tmp_path: Path) -> None:
    done = _run(
        [str(installed / "bin" / "python"), "-c", "import vinelpr; print(vinelpr.__file__)"],
        tmp_path,
    )
    location = Path(done.stdout.strip()).resolve()
    assert location.is_relative_to(installed.resolve()), location


def test_cli_runs_from_an_empty_folder(installed: Path, tmp_path: Path) -> None:
    vinelpr = str(installed / "bin" / "vinelpr")
    assert "--experiments" in _run([vinelpr, "demo", "--help"], tmp_path).stdout

    lines = _run([vinelpr, "reproduce", "--list"], tmp_path).stdout.splitlines()
    folder = Path(lines[0].removeprefix("experiments in ").rstrip(":"))
    assert folder.resolve().is_relative_to(installed.resolve()), lines[0]
    listed = [line.strip() for line in lines[1:]]
    shipped = sorted(p.stem for p in (PACKAGED / "experiments").glob("*.yaml"))
    assert listed == [name for name in shipped if name != "common"]
    assert "demo" in listed


def test_packaged_specs_name_packaged_configs(installed: Path, tmp_path: Path) -> None:
    """Every experiment loads from the installed copy, and every method's base training
    configuration is a file inside the installed package."""
    script = (
        "from vinelpr.experiments.spec import available_experiments, load_common, "
        "load_experiment\n"
        "for name in available_experiments():\n"
        "    spec = load_experiment(name)\n"
        "common = load_common(spec.folder)\n"
        "for method in common.methods:\n"
        "    print(common.method_config(method))\n"
    )
    done = _run([str(installed / "bin" / "python"), "-c", script], tmp_path)
    paths = [Path(line) for line in done.stdout.splitlines()]
    assert paths and all(p.is_file() for p in paths), paths
    assert all(p.is_relative_to(installed.resolve()) for p in paths), paths
