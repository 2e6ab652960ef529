"""Point-cloud readers and writers: hand-written files, round trips, real frames, failures."""

from __future__ import annotations

import csv
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vinelpr.errors import CloudFormatError
from vinelpr.io import (
    NonFinitePointsWarning,
    ReadReport,
    read_cloud,
    read_cloud_with_report,
    write_cloud,
)
from vinelpr.io.lzf import LzfError, lzf_compress, lzf_decompress

# --------------------------------------------------------------------------- helpers


def put(tmp_path: Path, name: str, content: bytes | str) -> Path:
    path = tmp_path / name
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    return path


def reference_lzf_decompress(data: bytes) -> bytes:
    """Byte-by-byte LZF decoder written straight from the format description."""
    out = bytearray()
    i = 0
    while i < len(data):
        ctrl = data[i]
        i += 1
        if ctrl < 32:
            out += data[i : i + ctrl + 1]
            i += ctrl + 1
        else:
            length = ctrl >> 5
            if length == 7:
                length += data[i]
                i += 1
            ref = len(out) - ((ctrl & 31) << 8) - data[i] - 1
            i += 1
            for _ in range(length + 2):
                out.append(out[ref])
                ref += 1
    return bytes(out)


def random_lzf_stream(rng: np.random.Generator, tokens: int) -> bytes:
    """A random valid LZF stream: literals and (often overlapping) back references."""
    stream = bytearray()
    produced = 0
    for _ in range(tokens):
        if produced == 0 or rng.random() < 0.4:
            run = int(rng.integers(1, 33))
            stream.append(run - 1)
            stream += rng.integers(0, 256, run, dtype=np.uint8).tobytes()
            produced += run
        else:
            length = int(rng.integers(3, 265))
            distance = int(rng.integers(1, min(produced, 8192) + 1))
            code, low = length - 2, distance - 1
            if code < 7:
                stream += bytes([(code << 5) | (low >> 8), low & 0xFF])
            else:
                stream += bytes([(7 << 5) | (low >> 8), code - 7, low & 0xFF])
            produced += length
    return bytes(stream)


PCD_HEAD = "VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type}\nCOUNT {count}\n"


def pcd_header(fields, size, type_, count, points, data) -> bytes:
    text = PCD_HEAD.format(fields=fields, size=size, type=type_, count=count)
    text += f"WIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    return text.encode("ascii")


# --------------------------------------------------------------------------- LZF


def test_lzf_literal_run_and_reference_by_hand() -> None:
    # literal "abc", then a 3-byte reference 3 back -> "abcabc"
    assert lzf_decompress(b"\x02abc\x20\x02", 6) == b"abcabc"
    # literal "a", then an extended reference (7 + 3) + 2 = 12 bytes at distance 1
    assert lzf_decompress(b"\x00a\xe0\x03\x00", 13) == b"a" * 13
    # a distance above 256 uses the low 5 bits of the control byte: 299 = 0x12B
    literal = bytes(range(256)) + bytes(range(44))
    stream = b"".join(
        bytes([len(literal[i : i + 32]) - 1]) + literal[i : i + 32] for i in range(0, 300, 32)
    )
    stream += b"\x21\x2b"
    assert lzf_decompress(stream, 303) == literal + literal[:3]


def test_lzf_matches_reference_decoder_on_random_streams() -> None:
    rng = np.random.default_rng(3)
    for tokens in (1, 2, 7, 60, 400):
        stream = random_lzf_stream(rng, tokens)
        expected = reference_lzf_decompress(stream)
        assert lzf_decompress(stream, len(expected)) == expected


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=3000), st.integers(0, 3))
def test_lzf_compressor_output_is_valid_lzf(data: bytes, alphabet_shift: int) -> None:
    # fewer distinct bytes -> more runs; the reference decoder checks validity
    data = bytes(b >> (8 - alphabet_shift) if alphabet_shift else b for b in data)
    compressed = lzf_compress(data)
    assert reference_lzf_decompress(compressed) == data
    assert lzf_decompress(compressed, len(data)) == data


def test_lzf_compressor_shrinks_runs() -> None:
    data = bytes(10_000) + b"\x01\x02\x03" + b"\x07" * 5000
    compressed = lzf_compress(data)
    assert len(compressed) < 200
    assert reference_lzf_decompress(compressed) == data


@pytest.mark.parametrize(
    ("stream", "size", "message"),
    [
        (b"\x05abc", 6, "truncated"),  # literal of 6 bytes, 3 present
        (b"\x00a\xe0", 13, "truncated"),  # extended reference cut short
        (b"\x00a\x20\x05", 4, "before the start"),  # distance 6 with 1 byte written
        (b"\x02abc", 5, "expands to 3 bytes"),
        (b"", 4, "empty"),
    ],
)
def test_lzf_corrupt_streams_raise(stream: bytes, size: int, message: str) -> None:
    with pytest.raises(LzfError, match=message):
        lzf_decompress(stream, size)


# --------------------------------------------------------------------------- CSV


def test_csv_header_normalised_and_extra_columns_any_order(tmp_path: Path) -> None:
    path = put(
        tmp_path,
        "scan.csv",
        "ring, Intensity ,Z, X,label,  y \n3,10,0.5,1.25,a,-2\n4,11.5,-0.5,2.5,bb,3e-1\n",
    )
    expected = np.array([[1.25, -2, 0.5, 10], [2.5, 0.3, -0.5, 11.5]], dtype=np.float32)
    np.testing.assert_array_equal(read_cloud(path), expected)


def test_csv_intensity_aliases_and_default(tmp_path: Path) -> None:
    refl = put(tmp_path, "r.csv", "x,y,z,reflectivity\n1,2,3,40\n")
    np.testing.assert_array_equal(read_cloud(refl), [[1, 2, 3, 40]])
    both = put(tmp_path, "b.csv", "reflectivity,x,y,z,intensity\n40,1,2,3,7\n")
    np.testing.assert_array_equal(read_cloud(both), [[1, 2, 3, 7]])
    none = put(tmp_path, "n.csv", "x,y,z,t\n1,2,3,99\n")
    np.testing.assert_array_equal(read_cloud(none), [[1, 2, 3, 0]])
    units = put(tmp_path, "u.csv", "#x [m],y [m],z (m),i\n1,2,3,4\n")
    np.testing.assert_array_equal(read_cloud(units), [[1, 2, 3, 4]])


@pytest.mark.parametrize(
    "text",
    [
        "x;y;z;intensity\n1;2;3;4\n5;6;7;8\n",
        "x\ty\tz\tintensity\n1\t2\t3\t4\n5\t6\t7\t8\n",
        "x y z intensity\n1 2  3 4\n5 6 7 8\n",
        "\ufeffx,y,z,intensity\r\n1,2,3,4\r\n\r\n5, 6 ,7,8",
    ],
)
def test_csv_delimiters_bom_crlf_blank_lines(tmp_path: Path, text: str) -> None:
    path = put(tmp_path, "d.csv", text)
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 4], [5, 6, 7, 8]])


def test_csv_header_only_is_an_empty_cloud(tmp_path: Path) -> None:
    points = read_cloud(put(tmp_path, "e.csv", "x,y,z,intensity\n"))
    assert points.shape == (0, 4)
    assert points.dtype == np.float32


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a,b,c\n1,2,3\n", r"no x/y/z among the columns \(found: 'a', 'b', 'c'\)"),
        ("x,y,intensity\n1,2,3\n", "no z"),
        ("1.0,2.0,3.0\n4,5,6\n", "no header row"),
        ("x,y,z\n1,2,3\n4,5\n", "line 3 has 2 fields but the header has 3"),
        ("x,y,z\n1,2,3\n4,5,6,7\n", "line 3 has 4 fields"),
        ("x,y,z\n1,2,3\n\n1,2,abc\n", r"cannot read 'abc' as a number \(data row 2, column 3\)"),
        ("x,y,z\n1,,3\n", r"malformed data rows: cannot read '' as a number \(data row 1, col"),
        ("x,x,y,z\n1,2,3,4\n", "appears more than once"),
        ("\nx,y,z\n", "first line is empty"),
    ],
)
def test_csv_malformed(tmp_path: Path, text: str, message: str) -> None:
    path = put(tmp_path, "bad.csv", text)
    with pytest.raises(CloudFormatError, match=message) as info:
        read_cloud(path)
    assert "bad.csv" in str(info.value)


# --------------------------------------------------------------------------- non-finite rows


def test_nonfinite_rows_dropped_counted_or_strict(tmp_path: Path) -> None:
    path = put(tmp_path, "n.csv", "x,y,z,intensity\n1,2,3,4\nnan,0,0,0\n5,6,7,8\n1,inf,2,3\n")
    with pytest.warns(NonFinitePointsWarning, match="dropped 2 of 4"):
        points = read_cloud(path)
    np.testing.assert_array_equal(points, [[1, 2, 3, 4], [5, 6, 7, 8]])
    points, report = read_cloud_with_report(path)
    assert report == ReadReport(num_read=4, num_dropped_nonfinite=2)
    assert report.num_points == 2 == len(points)
    with pytest.raises(CloudFormatError, match="2 of 4 points hold NaN"):
        read_cloud(path, strict=True)


def test_finite_file_gives_no_warning(tmp_path: Path) -> None:
    path = put(tmp_path, "f.csv", "x,y,z\n1,2,3\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        points, report = read_cloud_with_report(path, strict=True)
    assert report == ReadReport(1, 0)
    np.testing.assert_array_equal(points, [[1, 2, 3, 0]])


def test_values_beyond_float32_count_as_nonfinite(tmp_path: Path) -> None:
    data = struct.pack("<3d", 1e300, 0, 0) + struct.pack("<3d", 1, 2, 3)
    path = put(tmp_path, "big.pcd", pcd_header("x y z", "8 8 8", "F F F", "1 1 1", 2, "binary"))
    path.write_bytes(path.read_bytes() + data)
    points, report = read_cloud_with_report(path)
    assert report.num_dropped_nonfinite == 1
    np.testing.assert_array_equal(points, [[1, 2, 3, 0]])


# --------------------------------------------------------------------------- KITTI .bin


def test_bin_read_hand_written(tmp_path: Path) -> None:
    path = put(tmp_path, "000000.bin", struct.pack("<8f", 1, 2, 3, 0.5, -1, -2, -3, 0.25))
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 0.5], [-1, -2, -3, 0.25]])


def test_bin_truncated(tmp_path: Path) -> None:
    path = put(tmp_path, "t.bin", struct.pack("<7f", *range(7)))
    with pytest.raises(CloudFormatError, match="28 bytes is not a multiple of 16"):
        read_cloud(path)


# --------------------------------------------------------------------------- PCD


def test_pcd_ascii_with_multi_count_and_ignored_fields(tmp_path: Path) -> None:
    header = pcd_header(
        "x y z rgb hist intensity", "4 4 4 4 4 2", "F F F F F U", "1 1 1 1 3 1", 3, "ascii"
    )
    body = "1.5 2 3 4.2108e+06 9 9 9 17\n-1 -2.5 0.125 0 1 2 3 200\nnan nan nan 0 0 0 0 0\n"
    path = put(tmp_path, "a.pcd", header + body.encode())
    points, report = read_cloud_with_report(path)
    assert report == ReadReport(3, 1)
    np.testing.assert_array_equal(points, [[1.5, 2, 3, 17], [-1, -2.5, 0.125, 200]])


def test_pcd_binary_with_padding_and_counts(tmp_path: Path) -> None:
    header = pcd_header(
        "x y _ z _ intensity t", "4 4 1 4 1 2 8", "F F U F U U F", "1 1 3 1 2 1 1", 2, "binary"
    )
    record = "<ff3Bf2BHd"
    body = struct.pack(record, 1.0, 2.0, 9, 9, 9, 3.0, 7, 7, 100, 0.5)
    body += struct.pack(record, -4.0, 5.5, 0, 0, 0, 6.25, 0, 0, 65535, 1.5)
    path = put(tmp_path, "b.pcd", header + body)
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 100], [-4, 5.5, 6.25, 65535]])


@pytest.mark.parametrize(
    ("kind", "size", "code", "value"),
    [
        ("F", 4, "f", 0.75),
        ("F", 8, "d", -2.5),
        ("U", 1, "B", 255),
        ("U", 2, "H", 60000),
        ("U", 4, "I", 4_000_000),
        ("U", 8, "Q", 2**40),
        ("I", 1, "b", -128),
        ("I", 2, "h", -30000),
        ("I", 4, "i", -2_000_000),
        ("I", 8, "q", -(2**40)),
    ],
)
def test_pcd_binary_field_types(tmp_path: Path, kind: str, size: int, code: str, value) -> None:
    header = pcd_header("intensity x y z", f"{size} 4 4 4", f"{kind} F F F", "1 1 1 1", 1, "binary")
    path = put(tmp_path, "t.pcd", header + struct.pack(f"<{code}3f", value, 1, 2, 3))
    np.testing.assert_array_equal(read_cloud(path), np.float32([[1, 2, 3, value]]))


def test_pcd_binary_compressed_hand_made_lzf(tmp_path: Path) -> None:
    header = pcd_header(
        "x y z _ intensity", "4 4 4 4 2", "F F F U U", "1 1 1 1 1", 2, "binary_compressed"
    )
    # Column major: every field's values together; the padding field is 8 zero bytes.
    xyz_blocks = struct.pack("<2f", 1.0, -1.0) + struct.pack("<2f", 2, 4) + struct.pack("<2f", 3, 9)
    intensity_block = struct.pack("<2H", 7, 513)
    stream = b"".join(
        [
            b"\x17" + xyz_blocks,  # literal run of 0x17 + 1 = 24 bytes
            b"\x00\x00",  # literal run of one zero byte
            b"\xa0\x00",  # back reference: length (0xa0 >> 5) + 2 = 7, distance 0 + 1
            b"\x03" + intensity_block,  # literal run of 4 bytes
        ]
    )
    raw_size = 24 + 8 + 4
    path = put(tmp_path, "c.pcd", header + struct.pack("<II", len(stream), raw_size) + stream)
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 7], [-1, 4, 9, 513]])


def test_pcd_header_without_points_uses_width_height_and_is_case_insensitive(
    tmp_path: Path,
) -> None:
    text = "# comment\nfields x y z\nsize 4 4 4\ntype f f f\nwidth 2\nheight 1\ndata ascii\n"
    path = put(tmp_path, "UPPER.PCD", text + "1 2 3\n4 5 6\n")
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 0], [4, 5, 6, 0]])


def test_pcd_zero_points(tmp_path: Path) -> None:
    path = put(tmp_path, "z.pcd", pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 0, "binary"))
    assert read_cloud(path).shape == (0, 4)


def _pcd_case(fields="x y z", size="4 4 4", type_="F F F", count="1 1 1", points=2, data="binary"):
    return pcd_header(fields, size, type_, count, points, data)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\n", "no DATA line"),
        (_pcd_case(data="binary_lzf"), "PCD DATA must be one of"),
        (_pcd_case(size="4 4"), "3 FIELDS but 2 SIZE"),
        (_pcd_case(type_="F F X"), "unsupported TYPE X with SIZE 4"),
        (_pcd_case(size="4 4 3"), "unsupported TYPE F with SIZE 3"),
        (_pcd_case(fields="x y w"), "no z among the PCD fields"),
        (_pcd_case(count="1 1 0"), "COUNT values must be at least 1"),
        (_pcd_case() + struct.pack("<5f", *range(5)), "binary data is truncated: 20 bytes"),
        (_pcd_case(data="ascii") + b"1 2 3\n", "1 rows but POINTS is 2"),
        (_pcd_case(data="ascii") + b"1 2 3\n4 5\n", "malformed PCD ascii data"),
        (_pcd_case(data="ascii") + b"1 2 3 4\n5 6 7 8\n", "need 3"),
        (_pcd_case(data="binary_compressed") + b"\x01\x00", "lacks its 8-byte size header"),
        (
            _pcd_case(data="binary_compressed") + struct.pack("<II", 4, 20) + b"\x00",
            "raw size 20 does not match",
        ),
        (
            _pcd_case(data="binary_compressed") + struct.pack("<II", 9, 24) + b"\x03abc",
            "truncated: 4 of 9 compressed bytes",
        ),
        (
            _pcd_case(data="binary_compressed") + struct.pack("<II", 4, 24) + b"\x00a\x20\x05",
            "corrupt PCD binary_compressed data",
        ),
        (
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nPOINTS 2\nDATA ascii\n",
            "POINTS 2 disagrees with WIDTH",
        ),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nDATA ascii\n", "neither POINTS nor WIDTH"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n1 2 3\n", "unexpected line"),
        (b"FIELDS x y z\nSIZE a 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n", "must hold integers"),
    ],
)
def test_pcd_malformed(tmp_path: Path, content: bytes, message: str) -> None:
    path = put(tmp_path, "bad.pcd", content)
    with pytest.raises(CloudFormatError, match=message) as info:
        read_cloud(path)
    assert "bad.pcd" in str(info.value)


# --------------------------------------------------------------------------- PLY

PLY_ASCII = """ply
format ascii 1.0
comment made by hand
element camera 1
property float fov
element vertex 3
property float x
property float y
property float z
property uchar red
property float scalar_Intensity
element face 1
property list uchar int vertex_indices
end_header
60
1 2 3 255 0.5
-1 0 2.5 0 7
4 5 6 1 8
3 0 1 2
"""


def test_ply_ascii_skips_elements_before_and_after_vertex(tmp_path: Path) -> None:
    path = put(tmp_path, "a.ply", PLY_ASCII)
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 0.5], [-1, 0, 2.5, 7], [4, 5, 6, 8]])


def _ply_binary(order: str, fmt: str, before: str = "", before_data: bytes = b"") -> bytes:
    header = (
        f"ply\nformat {fmt} 1.0\n{before}element vertex 2\nproperty double x\n"
        "property float y\nproperty float z\nproperty ushort intensity\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    vertices = struct.pack(f"{order}dffH", 1.5, 2, 3, 9) + struct.pack(
        f"{order}dffH", -1, -2, -3, 60000
    )
    face = struct.pack(f"{order}B3i", 3, 0, 1, 1)
    return header.encode() + before_data + vertices + face


@pytest.mark.parametrize(
    ("order", "fmt"), [("<", "binary_little_endian"), (">", "binary_big_endian")]
)
def test_ply_binary(tmp_path: Path, order: str, fmt: str) -> None:
    path = put(tmp_path, "b.ply", _ply_binary(order, fmt))
    np.testing.assert_array_equal(read_cloud(path), [[1.5, 2, 3, 9], [-1, -2, -3, 60000]])


def test_ply_binary_fixed_element_before_vertex(tmp_path: Path) -> None:
    before = "element camera 2\nproperty float fov\nproperty uchar id\n"
    content = _ply_binary("<", "binary_little_endian", before, struct.pack("<fBfB", 1, 2, 3, 4))
    path = put(tmp_path, "c.ply", content)
    np.testing.assert_array_equal(read_cloud(path), [[1.5, 2, 3, 9], [-1, -2, -3, 60000]])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"plyx\n", "not a PLY file"),
        (b"PK\x03\x04", "not a PLY file"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "no end_header"),
        (b"ply\nelement vertex 0\nproperty float x\nend_header\n", "no format line"),
        (b"ply\nformat binary_middle_endian 1.0\nend_header\n", "unsupported PLY format"),
        (
            b"ply\nformat ascii 1.0\nelement face 1\nproperty float a\nend_header\n1\n",
            "no vertex element",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"end_header\n1 2\n",
            "no z among the PLY vertex properties",
        ),
        (b"ply\nformat ascii 1.0\nelement vertex x\nend_header\n", "bad PLY element line"),
        (b"ply\nformat ascii 1.0\nproperty float x\nend_header\n", "property before any element"),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n",
            "bad PLY property line",
        ),
        (b"ply\nformat ascii 1.0\nwhatever\nend_header\n", "unknown PLY header line"),
        (PLY_ASCII.replace("4 5 6 1 8\n3 0 1 2\n", "").encode(), "ascii data is truncated"),
        (
            PLY_ASCII.replace("4 5 6 1 8", "4 5 6 1").encode(),
            "data row 3 has 4 values, the rows before it have 5",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n1 2 3 4\n",
            "hold 4 values each, expected 3",
        ),
        (_ply_binary("<", "binary_little_endian")[:-20], "binary data is truncated"),
        (
            _ply_binary(
                "<",
                "binary_little_endian",
                "element e 1\nproperty list uchar int v\n",
                struct.pack("<Bi", 1, 5),
            ),
            "before the vertex element has list",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\nend_header\n",
            "vertex element has a list property",
        ),
    ],
)
def test_ply_malformed(tmp_path: Path, content: bytes, message: str) -> None:
    path = put(tmp_path, "bad.ply", content)
    with pytest.raises(CloudFormatError, match=message) as info:
        read_cloud(path)
    assert "bad.ply" in str(info.value)


# --------------------------------------------------------------------------- numpy files


def test_npy_shapes_and_dtypes(tmp_path: Path) -> None:
    three = tmp_path / "three.npy"
    np.save(three, np.array([[1, 2, 3]], dtype=np.int16))
    np.testing.assert_array_equal(read_cloud(three), [[1, 2, 3, 0]])
    five = tmp_path / "five.npy"
    np.save(five, np.array([[1, 2, 3, 4, 5.0]]))
    np.testing.assert_array_equal(read_cloud(five), [[1, 2, 3, 4]])
    record = tmp_path / "record.npy"
    table = np.zeros(2, dtype=[("intensity", "u1"), ("X", "f8"), ("y", "f4"), ("z", "f4")])
    table["X"], table["y"], table["z"], table["intensity"] = [1, 2], [3, 4], [5, 6], [7, 8]
    np.save(record, table)
    np.testing.assert_array_equal(read_cloud(record), [[1, 3, 5, 7], [2, 4, 6, 8]])


def test_npz_keys(tmp_path: Path) -> None:
    named = tmp_path / "named.npz"
    np.savez(named, times=np.arange(3), points=np.ones((2, 4)))
    np.testing.assert_array_equal(read_cloud(named), np.ones((2, 4)))
    single = tmp_path / "single.npz"
    np.savez(single, cloud=np.full((1, 3), 2.0))
    np.testing.assert_array_equal(read_cloud(single), [[2, 2, 2, 0]])
    several = tmp_path / "several.npz"
    np.savez(several, a=np.ones((1, 3)), b=np.ones((1, 3)))
    with pytest.raises(CloudFormatError, match=r"holds \['a', 'b'\]; expected a 'points'"):
        read_cloud(several)


def test_numpy_files_malformed(tmp_path: Path) -> None:
    pickled = tmp_path / "pickled.npy"
    np.save(pickled, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(CloudFormatError, match=r"pickled\.npy: not a loadable"):
        read_cloud(pickled)
    flat = tmp_path / "flat.npy"
    np.save(flat, np.arange(6.0))
    with pytest.raises(CloudFormatError, match=r"shape \(6,\)"):
        read_cloud(flat)
    record = tmp_path / "record.npy"
    np.save(record, np.zeros(3, dtype=[("x", "f4"), ("y", "f4")]))
    with pytest.raises(CloudFormatError, match=r"must be 1-D with fields x, y, z \(found fields"):
        read_cloud(record)
    text = tmp_path / "text.npy"
    np.save(text, np.array([["1", "2", "3"]]))
    with pytest.raises(CloudFormatError, match="non-numeric dtype"):
        read_cloud(text)
    pickled_npz = tmp_path / "pickled.npz"
    np.savez(pickled_npz, points=np.array([None, 1], dtype=object))
    with pytest.raises(CloudFormatError, match=r"pickled\.npz: cannot load array 'points'"):
        read_cloud(pickled_npz)
    garbage = put(tmp_path, "garbage.npz", b"not a zip archive at all")
    with pytest.raises(CloudFormatError, match=r"garbage\.npz: not a loadable \.npz"):
        read_cloud(garbage)
    npy_as_npz = tmp_path / "array.npz"
    with open(npy_as_npz, "wb") as handle:
        np.save(handle, np.ones((2, 3)))
    with pytest.raises(CloudFormatError, match=r"not an \.npz archive"):
        read_cloud(npy_as_npz)


# --------------------------------------------------------------------------- files and dispatch


def test_missing_empty_directory_and_unknown_extension(tmp_path: Path) -> None:
    with pytest.raises(CloudFormatError, match=r"missing\.pcd: no such file"):
        read_cloud(tmp_path / "missing.pcd")
    with pytest.raises(CloudFormatError, match=r"empty\.bin: empty file"):
        read_cloud(put(tmp_path, "empty.bin", b""))
    with pytest.raises(CloudFormatError, match="is a directory"):
        read_cloud((tmp_path / "dir.csv").mkdir() or tmp_path / "dir.csv")
    with pytest.raises(CloudFormatError, match=r"extension '\.las'; supported: \.csv"):
        read_cloud(put(tmp_path, "scan.las", b"LASF"))
    with pytest.raises(CloudFormatError, match=r"extension '\(none\)'"):
        read_cloud(put(tmp_path, "scan", b"1"))


def test_extension_is_case_insensitive(tmp_path: Path) -> None:
    path = put(tmp_path, "SCAN.CSV", "x,y,z\n1,2,3\n")
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 0]])


# --------------------------------------------------------------------------- writers

MIXED = np.array(
    [
        [1.5, -2.0, 0.25, 7.0],
        [0.1, 123456.79, -0.0, 1e-30],
        [3.4e38, -1.17549435e-38, 1e-45, 255.0],
        [np.pi, -np.e, 1 / 3, 0.0],
    ],
    dtype=np.float32,
)


@pytest.mark.parametrize(
    ("name", "pcd_format"),
    [
        ("c.csv", "binary"),
        ("k.bin", "binary"),
        ("p.pcd", "binary"),
        ("p.pcd", "ascii"),
        ("p.pcd", "binary_compressed"),
        ("v.ply", "binary"),
        ("a.npy", "binary"),
        ("a.npz", "binary"),
    ],
)
def test_round_trip_is_exact(tmp_path: Path, name: str, pcd_format: str) -> None:
    rng = np.random.default_rng(7)
    points = np.concatenate(
        [MIXED, (rng.normal(size=(500, 4)) * 10.0 ** rng.integers(-8, 9, (500, 1)))]
    ).astype(np.float32)
    path = write_cloud(tmp_path / name, points, pcd_format=pcd_format)
    back = read_cloud(path)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back.view(np.uint32), points.view(np.uint32))


def test_csv_text_is_short_and_exact(tmp_path: Path) -> None:
    path = write_cloud(tmp_path / "s.csv", [[1.5, -2, 0.25, 7], [0.1, 1e-5, 100, 0]])
    assert path.read_text() == "x,y,z,intensity\n1.5,-2,0.25,7\n0.1,1e-05,100,0\n"
    back = np.array([row for row in csv.reader(path.read_text().splitlines()[1:])], dtype=float)
    expected = np.float32([[1.5, -2, 0.25, 7], [0.1, 1e-5, 100, 0]])
    np.testing.assert_array_equal(back.astype(np.float32), expected)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=4, max_size=64)
)
def test_csv_float_text_round_trips(tmp_path_factory, values: list[float]) -> None:
    points = np.array(values[: len(values) // 4 * 4], dtype=np.float32).reshape(-1, 4)
    path = write_cloud(tmp_path_factory.mktemp("csv") / "h.csv", points)
    text_rows = path.read_text().splitlines()[1:]
    parsed = np.array([[float(v) for v in row.split(",")] for row in text_rows], dtype=np.float64)
    np.testing.assert_array_equal(parsed.astype(np.float32), points)


def test_written_binary_layouts_by_hand(tmp_path: Path) -> None:
    points = np.array([[1, 2, 3, 4], [5, 6, 7, 8]], dtype=np.float32)
    kitti = write_cloud(tmp_path / "k.bin", points).read_bytes()
    assert kitti == struct.pack("<8f", 1, 2, 3, 4, 5, 6, 7, 8)
    pcd = write_cloud(tmp_path / "p.pcd", points).read_bytes()
    head, body = pcd.split(b"DATA binary\n")
    assert b"FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n" in head
    assert b"WIDTH 2\nHEIGHT 1\n" in head and b"POINTS 2\n" in head
    assert body == kitti
    compressed = write_cloud(tmp_path / "c.pcd", points, pcd_format="binary_compressed")
    head, body = compressed.read_bytes().split(b"DATA binary_compressed\n")
    size, raw_size = struct.unpack_from("<II", body)
    assert raw_size == 32 and size == len(body) - 8
    assert reference_lzf_decompress(body[8:]) == struct.pack("<8f", 1, 5, 2, 6, 3, 7, 4, 8)
    ply = write_cloud(tmp_path / "v.ply", points).read_bytes()
    assert ply.startswith(b"ply\nformat binary_little_endian 1.0\nelement vertex 2\n")
    assert ply.endswith(b"end_header\n" + kitti)


def test_write_three_and_many_columns(tmp_path: Path) -> None:
    path = write_cloud(tmp_path / "three.csv", np.array([[1, 2, 3]], dtype=np.int64))
    np.testing.assert_array_equal(read_cloud(path), [[1, 2, 3, 0]])
    path = write_cloud(tmp_path / "six.bin", np.arange(12.0).reshape(2, 6))
    np.testing.assert_array_equal(read_cloud(path), [[0, 1, 2, 3], [6, 7, 8, 9]])


def test_write_empty_cloud(tmp_path: Path) -> None:
    for name in ("e.csv", "e.pcd", "e.npz", "e.ply"):
        path = write_cloud(tmp_path / name, np.empty((0, 4), dtype=np.float32))
        assert read_cloud(path).shape == (0, 4)


@pytest.mark.parametrize(
    ("name", "points", "kwargs", "message"),
    [
        ("a.csv", np.ones((3, 2)), {}, r"shape \(N, 3\) or \(N, >=4\), got \(3, 2\)"),
        ("a.csv", np.ones(4), {}, r"got \(4,\)"),
        ("a.csv", np.ones((2, 3), dtype=complex), {}, "real numbers"),
        ("a.csv", np.array([["a", "b", "c"]]), {}, "real numbers"),
        ("a.las", np.ones((2, 3)), {}, r"cannot write point clouds with extension '\.las'"),
        ("a.pcd", np.ones((2, 3)), {"pcd_format": "lzf"}, "unknown pcd_format 'lzf'"),
    ],
)
def test_write_rejects_bad_input_and_keeps_old_file(
    tmp_path: Path, name: str, points, kwargs, message: str
) -> None:
    old = put(tmp_path, name, b"old content")
    with pytest.raises(CloudFormatError, match=message):
        write_cloud(old, points, **kwargs)
    assert old.read_bytes() == b"old content"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_write_creates_parent_and_replaces_atomically(tmp_path: Path) -> None:
    target = tmp_path / "deep" / "dir" / "scan.csv"
    write_cloud(target, np.ones((2, 4)))
    write_cloud(target, np.zeros((1, 4)))
    np.testing.assert_array_equal(read_cloud(target), np.zeros((1, 4)))
    assert [p.name for p in target.parent.iterdir()] == ["scan.csv"]


# --------------------------------------------------------------------------- real frames


def _csv_module_reference(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array(rows[1:], dtype=np.float64)


@pytest.mark.parametrize(
    ("name", "count"),
    [("vlp16_revolution.csv", 17_949), ("os1_64_frame.csv", 16_749), ("os1_16_from_64.csv", 3_836)],
)
def test_real_frames(real_data_dir: Path, name: str, count: int) -> None:
    path = real_data_dir / name
    points, report = read_cloud_with_report(path, strict=True)
    assert points.shape == (count, 4) and points.dtype == np.float32
    assert report == ReadReport(count, 0)
    header, table = _csv_module_reference(path)
    assert header[:4] == ["x", "y", "z", "intensity"]
    first = path.read_text().splitlines()[1].split(",")
    np.testing.assert_array_equal(points[0], np.float32([float(v) for v in first[:4]]))
    np.testing.assert_array_equal(points, table[:, :4].astype(np.float32))


def test_real_vlp16_ranges(real_data_dir: Path) -> None:
    points = read_cloud(real_data_dir / "vlp16_revolution.csv")
    distance = np.linalg.norm(points[:, :3].astype(np.float64), axis=1)
    assert distance.min() == pytest.approx(2.430, abs=1e-3)
    assert np.median(distance) == pytest.approx(9.972, abs=1e-3)
    assert distance.max() == pytest.approx(109.848, abs=1e-3)
    assert points[:, 3].min() == 0 and points[:, 3].max() == 213


@pytest.mark.parametrize("name", ["r.csv", "r.pcd", "r.bin", "r.ply", "r.npz"])
def test_real_frame_round_trips(real_data_dir: Path, tmp_path: Path, name: str) -> None:
    points = read_cloud(real_data_dir / "os1_16_from_64.csv")
    np.testing.assert_array_equal(read_cloud(write_cloud(tmp_path / name, points)), points)
