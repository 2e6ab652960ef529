"""vinelpr.artefacts: atomic writes with a SHA-256 sidecar, checked reads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vinelpr.artefacts import Artefact
from vinelpr.checksum import checksum_path, sha256_bytes
from vinelpr.errors import ChecksumError, VinelprError


class ThingError(VinelprError):
    pass


THING = Artefact("thing", "vinelpr-thing", 2, ThingError, "test thing")


def _load(path: Path) -> object:
    return json.loads(path.read_bytes())


def _payload(**change: object) -> bytes:
    return json.dumps({"format": "vinelpr-thing", "format_version": 2, **change}).encode()


def test_write_then_read_checks_the_sidecar(tmp_path: Path) -> None:
    data = _payload(value=1)
    target = THING.write(tmp_path / "sub" / "a.thing", data)
    assert target.read_bytes() == data
    assert checksum_path(target).read_text() == f"{sha256_bytes(data)}  a.thing\n"
    assert THING.read(target, _load)["value"] == 1
    target.write_bytes(_payload(value=2))  # changed after it was written
    with pytest.raises(ChecksumError, match="thing does not match its SHA-256"):
        THING.read(target, _load)
    checksum_path(target).unlink()  # a file without its sidecar is read unchecked
    assert THING.read(target, _load)["value"] == 2


def test_writing_yields_a_temporary_file_and_leaves_the_target_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "b.thing"
    with THING.writing(target) as tmp:
        assert tmp != target
        tmp.write_bytes(_payload())
    assert THING.source(target) == target and checksum_path(target).is_file()
    with pytest.raises(RuntimeError), THING.writing(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("disk full")
    assert target.read_bytes() == _payload()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.thing", "b.thing.sha256"]


def test_missing_unreadable_foreign_and_newer_files_raise_the_kind_error(tmp_path: Path) -> None:
    with pytest.raises(ThingError, match="thing file not found"):
        THING.read(tmp_path / "none.thing", _load)
    bad = tmp_path / "bad.thing"
    bad.write_bytes(b"\x80 not json")

    def load_bytes(path: Path) -> object:
        raise EOFError("ran out of input")

    with pytest.raises(ThingError, match=r"not a readable thing \(truncated or corrupt\?\)"):
        THING.read(bad, load_bytes)
    other = THING.write(tmp_path / "other.thing", _payload(format="vinelpr-other"))
    with pytest.raises(ThingError, match="not a vinelpr test thing"):
        THING.read(other, _load)
    newer = THING.write(tmp_path / "newer.thing", _payload(format_version=3))
    with pytest.raises(ThingError, match="thing format version 3; this vinelpr reads version 2"):
        THING.read(newer, _load)
