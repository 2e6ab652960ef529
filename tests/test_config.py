"""Typed configuration: YAML loading, overrides and errors that name the key path."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from vinelpr.config import (
    VinelprConfig,
    apply_overrides,
    config_hash,
    load_config,
    parse_override,
    save_config,
)
from vinelpr.errors import ConfigError


def test_defaults_are_the_papers() -> None:
    config = load_config()
    assert config.fusion.split_range == 10.0
    assert config.fusion.voxel_size == 0.1
    assert config.fusion.range_mode == "xy"
    assert config.fusion.pair_tolerance_s == 0.05
    assert config.preprocess.scale == 60.0
    assert config.preprocess.quantization == 0.01
    assert config.data.positive_radius == 5.0
    assert config.data.negative_radius == 13.0


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("a.b=3", (["a", "b"], 3)),
        ("a=0.5", (["a"], 0.5)),
        ("x.y.z=true", (["x", "y", "z"], True)),
        ("s=[livox, velodyne]", (["s"], ["livox", "velodyne"])),
        ("n=null", (["n"], None)),
        ("name=hello world", (["name"], "hello world")),
        ("empty=", (["empty"], "")),
    ],
)
def test_parse_override_reads_values_as_yaml(text: str, expected: tuple) -> None:
    assert parse_override(text) == expected


@pytest.mark.parametrize("text", ["noequals", "=3", "a..b=1", ".a=1"])
def test_parse_override_rejects_malformed(text: str) -> None:
    with pytest.raises(ConfigError):
        parse_override(text)


def test_apply_overrides_nests_and_does_not_mutate() -> None:
    base = {"a": {"b": 1}}
    result = apply_overrides(base, ["a.c=2", "d.e=x"])
    assert result == {"a": {"b": 1, "c": 2}, "d": {"e": "x"}}
    assert base == {"a": {"b": 1}}


def test_override_through_a_value_is_an_error() -> None:
    with pytest.raises(ConfigError, match=r"a\.b is a value"):
        apply_overrides({"a": {"b": 1}}, ["a.b.c=2"])


def test_yaml_and_overrides_combine(tmp_path: Path) -> None:
    file = tmp_path / "c.yaml"
    file.write_text("fusion:\n  split_range: 12.5\nrun:\n  name: exp\n")
    config = load_config(file, ["fusion.voxel_size=0.2", "data.sensors=[fused]"])
    assert config.fusion.split_range == 12.5
    assert config.fusion.voxel_size == 0.2
    assert config.data.sensors == ["fused"]
    assert config.run.run_dir == Path("runs") / "exp"


def test_unknown_key_names_the_path(tmp_path: Path) -> None:
    file = tmp_path / "c.yaml"
    file.write_text("data:\n  resample_distnce: 2\n")
    with pytest.raises(ConfigError, match=r"data\.resample_distnce: unknown key"):
        load_config(file)
    with pytest.raises(ConfigError, match=r"fusion\.nope: unknown key"):
        load_config(None, ["fusion.nope=1"])
    with pytest.raises(ConfigError, match=r"bogus: unknown key"):
        load_config(None, ["bogus=1"])


def test_wrong_type_names_the_path() -> None:
    with pytest.raises(ConfigError, match=r"fusion\.split_range"):
        load_config(None, ["fusion.split_range=far"])
    with pytest.raises(ConfigError, match=r"fusion\.range_mode"):
        load_config(None, ["fusion.range_mode=polar"])
    with pytest.raises(ConfigError, match=r"fusion\.voxel_size"):
        load_config(None, ["fusion.voxel_size=-1"])


def test_bad_files_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(listing)
    broken = tmp_path / "broken.yaml"
    broken.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(broken)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert load_config(empty) == VinelprConfig()


def test_saved_config_loads_back_identically(tmp_path: Path) -> None:
    config = load_config(None, ["run.name=x", "fusion.split_range=8", "data.root=/data/site"])
    path = save_config(config, tmp_path / "run" / "config.yaml")
    assert yaml.safe_load(path.read_text())["fusion"]["split_range"] == 8.0
    assert load_config(path) == config
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp.yaml")]


def test_config_hash_is_stable_and_sensitive() -> None:
    a = load_config()
    b = load_config()
    c = load_config(None, ["fusion.voxel_size=0.2"])
    assert config_hash(a) == config_hash(b)
    assert config_hash(a) != config_hash(c)
    assert config_hash(a.preprocess) == config_hash(c.preprocess)
    assert config_hash({"x": 1, "y": 2}) == config_hash({"y": 2, "x": 1})
