"""End-to-end training runs on a small synthetic dataset written in the TEMPO-VINE layout:
learning, run folder, checkpoints, exact resume, early stopping, configuration checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from vinelpr.config import load_config, validate_config
from vinelpr.datasets.campaigns import write_campaigns_yaml
from vinelpr.datasets.layouts import get_layout
from vinelpr.datasets.layouts.tempo_vine import run_name, write_gps_csv
from vinelpr.errors import ConfigError
from vinelpr.io import utm_to_latlon
from vinelpr.training import TrainingRunConfig, run_training

ORIGIN = (400_000.0, 5_000_000.0)
VIEW = 12.0
DATES = {"01": ("2025-02-15", "early_growth"), "05": ("2025-06-25", "flowering")}
TINY_MODEL = (
    "model.options={stem_channels: 8, encoder_channels: [8, 16, 16, 32], "
    "decoder_channels: 32, descriptor_dim: 32}"
)


def write_corridor_dataset(
    root: Path, seed: int = 0, length: float = 100.0, spacing: float = 2.0
) -> Path:
    """Posts of random heights scattered along a 100 m corridor; runs run1 and run3 of
    campaigns 01 and 05 drive along it (0.6 m apart) and see the posts within 12 m, in the
    robot frame, with point dropout, noise and a little yaw; RTK GPS at every scan."""
    rng = np.random.default_rng(seed)
    count = int(length + 2 * VIEW)
    posts = np.column_stack(
        [
            rng.uniform(-VIEW, length + VIEW, count),
            rng.uniform(-8.0, 8.0, count),
            rng.uniform(0.6, 3.5, count),
        ]
    )
    world = np.concatenate(
        [
            np.column_stack([np.full(len(z), x), np.full(len(z), y), z])
            for x, y, h in posts
            for z in [np.arange(0.0, h, 0.15)]
        ]
    )
    write_campaigns_yaml(root, DATES)
    t0 = 1_750_000_000 * 10**9
    for ci, campaign in enumerate(DATES):
        for ri, run in enumerate(("run1", "run3")):
            folder = run_name(run, campaign, "vineyard")
            run_id = get_layout("tempo_vine").checked_run("vineyard", folder)
            xs = np.arange(0.0, length + 1e-9, spacing) + rng.uniform(-0.2, 0.2)
            ys = 0.6 * ri + rng.normal(0.0, 0.1, len(xs))
            stamps = t0 + (ci * 10 + ri) * 10**12 + np.arange(len(xs)) * 10**9
            for x, y, stamp in zip(xs, ys, stamps, strict=True):
                near = world[np.hypot(world[:, 0] - x, world[:, 1] - y) < VIEW]
                local = near[rng.random(len(near)) < 0.7] - [x, y, 0.0]
                yaw = rng.uniform(-0.05, 0.05)
                rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
                local[:, :2] = local[:, :2] @ rotation.T
                local += rng.normal(0.0, 0.02, local.shape)
                ground = np.column_stack(
                    [rng.uniform(-VIEW, VIEW, (150, 2)), rng.normal(0.0, 0.02, 150)]
                )
                cloud = np.vstack([local, ground])
                cloud = np.column_stack([cloud, np.full(len(cloud), 10.0)]).astype(np.float32)
                get_layout("tempo_vine").write_scan(root, run_id, "livox", int(stamp), cloud)
            lat, lon = utm_to_latlon(ORIGIN[0] + xs, ORIGIN[1] + ys, "32N")
            write_gps_csv(
                get_layout("tempo_vine").gps_file(root, run_id),
                stamps,
                lat,
                lon,
                np.full(len(xs), 200.0),
                status=np.full(len(xs), 4),
            )
    return root


@pytest.fixture(scope="module")
def corridor(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_corridor_dataset(tmp_path_factory.mktemp("corridor"))


def make_config(data: Path, runs: Path, name: str, *overrides: str) -> TrainingRunConfig:
    base = [
        f"run.name={name}",
        f"run.runs_dir={runs}",
        "run.threads=1",
        "run.seed=0",
        f"data.root={data}",
        "data.resample_distance=0",
        TINY_MODEL,
        "loss.matryoshka.dims=[8, 16, 32]",
        "train.batch_size=16",
        "train.epochs=2",
        "train.milestones=[100]",
        f"train.cache_dir={runs / 'cache'}",
        "train.progress=false",
        "validation.zones=2",
        "validation.zone_radius=12",
        "validation.max_share=1.0",  # the figures below were measured with whole zones
    ]
    return load_config(None, [*base, *overrides], schema=TrainingRunConfig)


def _history(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "metrics.json").read_text())


def _random_ranking_recall_at_1(run_dir: Path, config: TrainingRunConfig) -> float:
    """Expected Recall@1 of a random ranking: per query, the share of true matches in its
    database (the held-out scans of the other sequences), averaged over queries."""
    from vinelpr.training import prepare_data

    held_out = prepare_data(config).validation
    xy = held_out.positions()
    keys = np.array([f"{c}/{r}" for c, r in zip(held_out.campaign, held_out.run, strict=True)])
    shares = []
    for q in range(len(held_out)):
        database = keys != keys[q]
        d = np.hypot(*(xy[database] - xy[q]).T)
        if (d <= 5.0).any():
            shares.append((d <= 5.0).mean())
    return 100.0 * float(np.mean(shares))


def test_training_raises_validation_recall(corridor: Path, tmp_path: Path) -> None:
    """Seed 0, 6 epochs of batch 32 at lr 3e-3 on the 108 training scans; 96 held-out
    scans in two 12 m zones. Measured validation Recall@1 by epoch: 25.0 (untrained),
    44.8, 51.0, 60.4, 59.4, 61.5, 66.7; a random ranking scores 18.6 on average. (Seeds
    1-3 reach 54.2, 61.5 and 67.7 from 33.3, 19.8 and 27.1: the margins below hold.)"""
    config = make_config(
        corridor, tmp_path, "learn", "train.epochs=6", "train.batch_size=32", "train.lr=0.003"
    )
    run_dir = run_training(config, echo=lambda _: None)
    history = _history(run_dir)
    untrained = history[0]["val_recall_at_1"]
    best = max(row["val_recall_at_1"] for row in history[1:])
    random_ranking = _random_ranking_recall_at_1(run_dir, config)
    assert history[0]["epoch"] == 0 and len(history) == 7
    assert random_ranking == pytest.approx(18.6, abs=0.1)
    assert untrained < random_ranking + 15.0
    assert best >= untrained + 15.0, (untrained, best)
    assert best >= random_ranking + 25.0, (random_ranking, best)


def test_resume_continues_bit_identically(corridor: Path, tmp_path: Path) -> None:
    """Two epochs in one go equal one epoch plus a resumed one, to the bit (CPU, seed 0),
    with augmentation, multistage chunks and batch expansion (after epoch 2, whose active
    fraction is 0.993 < 1)."""
    options = (
        "train.chunk_size=6",
        "train.batch_size_limit=24",
        "train.batch_expansion_threshold=1.0",
        "train.max_batches_per_epoch=3",
        "train.milestones=[1]",
        "validation.enabled=false",
    )
    straight = run_training(make_config(corridor, tmp_path, "straight", *options), echo=print)
    first = make_config(corridor, tmp_path, "split", *options, "train.epochs=1")
    run_training(first, echo=print)
    resumed = make_config(corridor, tmp_path, "split", *options, "train.epochs=2")
    split = run_training(resumed, resume=True, echo=print)

    a = torch.load(straight / "last.pt", weights_only=True)
    b = torch.load(split / "last.pt", weights_only=True)
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for key, value in a["state_dict"].items():
        assert torch.equal(value, b["state_dict"][key]), key
    ta, tb = a["extra"]["trainer"], b["extra"]["trainer"]
    assert ta["epoch"] == tb["epoch"] == 2
    assert ta["sampler"] == tb["sampler"] and ta["sampler"]["batch_size"] == 22
    assert ta["scheduler"]["last_epoch"] == tb["scheduler"]["last_epoch"] == 2
    states = zip(ta["optimizer"]["state"].values(), tb["optimizer"]["state"].values(), strict=True)
    for ga, gb in states:
        assert torch.equal(ga["exp_avg"], gb["exp_avg"])
    losses = [[row["loss"] for row in _history(run)] for run in (straight, split)]
    assert losses[0] == losses[1]
    assert [row["next_batch_size"] for row in _history(split)] == [16, 22]


def test_run_folder_holds_config_metrics_and_checkpoints(corridor: Path, tmp_path: Path) -> None:
    from vinelpr.models import load_checkpoint

    config = make_config(corridor, tmp_path, "folder", "train.max_batches_per_epoch=2")
    run_dir = run_training(config, echo=lambda _: None)
    assert run_dir == tmp_path / "folder"
    saved = load_config(run_dir / "config.yaml", schema=TrainingRunConfig)
    assert saved == config
    rows = _history(run_dir)
    assert [row["epoch"] for row in rows] == [0, 1, 2]
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"epoch", "loss", "active_fraction", "val_recall_at_1", "val_recall_at_1pct"} <= set(
        header
    )
    model, payload = load_checkpoint(run_dir / "best.pt")
    assert model.descriptor_dim == 32 and "trainer" not in payload["extra"]
    assert payload["extra"]["input_config"]["kind"] == "sparse"
    assert payload["extra"]["epoch"] in (1, 2)
    last = torch.load(run_dir / "last.pt", weights_only=True)
    assert set(last["extra"]["trainer"]) >= {"optimizer", "scheduler", "sampler", "rng"}
    assert not list(run_dir.glob(".*.tmp*"))  # atomic writes leave no temporary files


def test_existing_run_needs_resume_and_resume_needs_the_same_config(
    corridor: Path, tmp_path: Path
) -> None:
    options = ("train.epochs=1", "train.max_batches_per_epoch=1", "validation.enabled=false")
    config = make_config(corridor, tmp_path, "once", *options)
    run_training(config, echo=lambda _: None)
    with pytest.raises(ConfigError, match="--resume"):
        run_training(config, echo=lambda _: None)
    changed = make_config(corridor, tmp_path, "once", *options, "train.lr=0.01")
    with pytest.raises(ConfigError, match=r"train\.lr"):
        run_training(changed, resume=True, echo=lambda _: None)
    from vinelpr.training import TrainingCheckpointError

    with pytest.raises(TrainingCheckpointError, match="does not exist"):
        run_training(make_config(corridor, tmp_path, "never", *options), resume=True)


def test_configuration_errors_name_their_keys(corridor: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"selection\.sensor.*velodyne.*livox"):
        run_training(make_config(corridor, tmp_path, "s", "selection.sensor=velodyne"))
    with pytest.raises(ConfigError, match=r"loss\.matryoshka\.dims"):
        run_training(make_config(corridor, tmp_path, "m", "loss.matryoshka.dims=[64, 128, 192]"))
    with pytest.raises(ConfigError, match=r"data\.root"):
        run_training(make_config(corridor, tmp_path, "r", "data.root=null"))
    with pytest.raises(ConfigError, match=r"model\.options"):
        run_training(make_config(corridor, tmp_path, "o", "model.options={bogus: 1}"))
    with pytest.raises(ConfigError, match="validation"):
        run_training(make_config(corridor, tmp_path, "v", "validation.zone_radius=200"))
    assert not any((tmp_path / name).exists() for name in "smrov")  # no run folder left


def test_validation_inputs_are_the_unaugmented_model_inputs(corridor: Path) -> None:
    from vinelpr.io import read_cloud
    from vinelpr.preprocess.backbone import preprocess_cloud
    from vinelpr.training import CloudStore, build_training_model, training_input_config

    config = make_config(corridor, Path("unused"), "x")
    model = build_training_model(config)
    input_config = training_input_config(model, config.preprocess)
    paths = sorted(str(p) for p in corridor.rglob("*.csv") if "pointcloud" in str(p))[:3]
    store = CloudStore(paths, input_config)
    for i, path in enumerate(paths):
        expected = preprocess_cloud(read_cloud(path), input_config)
        got = store.model_input(i)
        assert np.array_equal(got.coords, expected.coords)
        assert np.array_equal(got.feats, expected.feats)


def test_training_defaults_are_the_papers() -> None:
    config = TrainingRunConfig()
    assert config.model.name == "minkunext_vine"
    assert config.loss.name == "truncated_smooth_ap"
    assert (config.loss.smooth_ap.tau, config.loss.smooth_ap.positives_per_query) == (0.01, 4)
    assert config.loss.matryoshka.dims == [64, 128, 192]
    assert config.loss.matryoshka.weights == [1.0, 0.5, 0.25]
    t = config.train
    assert (t.lr, t.weight_decay, t.milestones, t.gamma, t.epochs) == (
        1e-3,
        1e-4,
        [75, 150],
        0.1,
        200,
    )
    assert (t.batch_size, t.batch_expansion_rate, t.batch_expansion_threshold) == (2048, 1.4, 0.7)
    assert (config.data.positive_radius, config.data.negative_radius) == (5.0, 13.0)
    with pytest.raises(ConfigError, match="batch_size_limit"):
        validate_config({"train": {"batch_size": 64, "batch_size_limit": 32}}, TrainingRunConfig)
    with pytest.raises(ConfigError, match=r"train\.epoch: unknown key"):
        validate_config({"train": {"epoch": 3}}, TrainingRunConfig)


CONFIGS = sorted((Path(__file__).resolve().parent.parent / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_configs_validate_and_build(path: Path) -> None:
    from vinelpr.training import build_training_loss, build_training_model

    config = load_config(path, schema=TrainingRunConfig)
    assert yaml.safe_load(path.read_text())["run"]["name"] == config.run.name
    model_name = config.model.name
    assert model_name in path.stem.replace("-", "_")
    if config.loss.matryoshka.enabled:
        from vinelpr.models import model_config

        dim = model_config(model_name, **config.model.options).descriptor_dim
        build_training_loss(config.loss, dim)
    del build_training_model


TORCHRUN_WORKER = """
import sys
from vinelpr.config import load_config
from vinelpr.training import TrainingRunConfig, run_training

run_training(load_config(sys.argv[1], schema=TrainingRunConfig), echo=print)
"""


@pytest.mark.slow
def test_torchrun_two_processes_train_like_one(corridor: Path, tmp_path: Path) -> None:
    """``torchrun --nproc_per_node 2`` trains the same weights as one process whose
    multistage chunks are the two ranks' shares (batch norm statistics per share). The
    running statistics differ by design: rank 0's are kept, one process updates them
    once per chunk."""
    import os
    import subprocess
    import sys

    from vinelpr.config import save_config

    options = (
        "train.epochs=1",
        "train.max_batches_per_epoch=3",
        "train.chunk_size=8",
        "validation.enabled=false",
    )
    one = run_training(make_config(corridor, tmp_path, "one", *options), echo=lambda _: None)
    config = make_config(corridor, tmp_path, "two", *options)
    save_config(config, tmp_path / "two.yaml")
    script = tmp_path / "worker.py"
    script.write_text(TORCHRUN_WORKER)
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    command += ["--nproc_per_node=2", str(script), str(tmp_path / "two.yaml")]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert done.stdout.count("run folder:") == 1  # only rank 0 reports
    a = torch.load(one / "last.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "two" / "last.pt", weights_only=True)["state_dict"]
    weights = [k for k in a if not k.endswith(("running_mean", "running_var", "_tracked"))]
    assert len(weights) > 50
    for key in weights:
        assert torch.allclose(a[key].double(), b[key].double(), rtol=1e-4, atol=1e-5), key


def test_early_stopping_and_best_epoch_follow_the_validation_metric() -> None:
    from vinelpr.datasets import TrainingPairs
    from vinelpr.training import (
        AugmentConfig,
        Augmenter,
        PairBatchSampler,
        PairMasks,
        TrainConfig,
        Trainer,
        ValidationResult,
    )

    scores = iter([50.0, 60.0, 55.0, 60.0, 70.0])

    def validator(_: torch.nn.Module) -> ValidationResult:
        value = next(scores)
        return ValidationResult(value, value, 10, 0, 2)

    positives = [np.array([1]), np.array([0]), np.array([3]), np.array([2])]
    pairs = TrainingPairs(positives, [np.array([0, 1])] * 2 + [np.array([2, 3])] * 2, 5.0, 13.0)
    trainer = Trainer(
        torch.nn.Linear(2, 2),
        torch.nn.Identity(),
        PairBatchSampler(positives, batch_size=4),
        PairMasks(pairs),
        None,  # type: ignore[arg-type]
        Augmenter(AugmentConfig()),
        None,  # type: ignore[arg-type]
        TrainConfig(early_stop_patience=2),
        validator=validator,
    )
    reports = []
    for _ in range(4):
        trainer.epoch += 1
        reports.append(trainer.finish_epoch({"epoch": trainer.epoch}, last=False))
    assert [r.improved for r in reports] == [True, True, False, False]
    assert [r.stop for r in reports] == [False, False, False, True]  # 2 without improvement
    assert trainer.best_epoch == 2 and trainer.best_value == 60.0
    assert [row["val_recall_at_1"] for row in trainer.history] == [50.0, 60.0, 55.0, 60.0]


BASELINES = {
    "minkunext": (
        "model.options={stem_channels: 8, encoder_channels: [8, 8, 16, 16], "
        "decoder_channels: [16, 16, 8], descriptor_dim: 16}",
        "loss.name=truncated_smooth_ap",
    ),
    "minkloc3dv2": (
        "model.options={planes: [8, 16, 8, 8], descriptor_dim: 16}",
        "loss.name=triplet",
    ),
    "pointnetvlad": (
        "model.options={num_points: 256, feature_size: 32, num_clusters: 4, descriptor_dim: 16}",
        "loss.name=lazy_quadruplet",
    ),
}


@pytest.mark.parametrize("model", sorted(BASELINES))
def test_baselines_train_with_their_losses(model: str, corridor: Path, tmp_path: Path) -> None:
    config = make_config(
        corridor,
        tmp_path,
        model,
        f"model.name={model}",
        *BASELINES[model],
        "loss.matryoshka.enabled=false",
        "train.epochs=1",
        "train.max_batches_per_epoch=2",
    )
    run_dir = run_training(config, echo=lambda _: None)
    rows = _history(run_dir)
    assert np.isfinite(rows[1]["loss"]) and 0.0 <= rows[1]["active_fraction"] <= 1.0
    assert rows[1]["val_queries"] > 0
    from vinelpr.models import load_checkpoint

    loaded, _ = load_checkpoint(run_dir / "last.pt")
    assert loaded.name == model


def test_unreadable_or_empty_scans_are_errors_naming_the_file(tmp_path: Path) -> None:
    from vinelpr.errors import DatasetError
    from vinelpr.preprocess.backbone import ModelInputConfig
    from vinelpr.training import CloudStore

    broken = tmp_path / "broken.csv"
    broken.write_text("x,y,z,intensity\n1,2\n")
    far = tmp_path / "far.csv"
    far.write_text("x,y,z,intensity\n100,0,0,1\n")
    store = CloudStore([str(broken), str(far)], ModelInputConfig())
    with pytest.raises(DatasetError, match=r"broken\.csv"):
        store.normalized(0)
    with pytest.raises(DatasetError, match=r"far\.csv"):
        store.model_input(1)


def test_validation_zones_hold_out_at_most_their_share(corridor: Path) -> None:
    from vinelpr.datasets.splits import zone_mask
    from vinelpr.training import prepare_data

    whole = prepare_data(make_config(corridor, Path("unused"), "w"))
    capped = prepare_data(make_config(corridor, Path("unused"), "c", "validation.max_share=0.15"))
    total = len(whole.train) + len(whole.validation)
    assert len(whole.validation) > 0.15 * total  # 12 m zones hold more than the share
    assert 0 < len(capped.validation) <= 0.15 * total
    assert len(capped.train) + len(capped.validation) == total
    assert 0 < capped.validation_radius < 12.0
    np.testing.assert_array_equal(capped.validation_centres, whole.validation_centres)
    inside = zone_mask(
        np.concatenate([capped.train.positions(), capped.validation.positions()]),
        capped.validation_centres,
        capped.validation_radius,
    )
    assert inside.sum() == len(capped.validation)
    assert capped.validation_zones() == {
        "centres": capped.validation_centres.tolist(),
        "radius": capped.validation_radius,
    }
    assert any(f"of {total})" in note and "%" in note for note in capped.notes)


def test_a_single_sequence_trains_without_validation_and_says_so(corridor: Path) -> None:
    from vinelpr.training import prepare_data

    one = prepare_data(
        make_config(corridor, Path("unused"), "x", "selection.runs=[run1]",
                    "selection.campaigns=['01']")
    )  # fmt: skip
    assert one.validation is None
    assert any("validation: off" in note for note in one.notes)
    assert len(one.train.unique("run")) == 1
    two = prepare_data(make_config(corridor, Path("unused"), "x", "selection.campaigns=['01']"))
    assert two.validation is not None and len(two.validation.unique("run")) == 2
