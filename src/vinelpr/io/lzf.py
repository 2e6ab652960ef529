"""LZF decompression and a simple, vectorised LZF compressor.

LZF is the byte-oriented LZ77 variant that PCL uses for ``binary_compressed``
PCD files. A stream is a sequence of tokens, each starting with a control byte
``c``:

- ``c < 32``: a literal run; the next ``c + 1`` bytes are copied to the output.
- ``c >= 32``: a back reference of length ``(c >> 5) + 2``; when ``c >> 5 == 7``
  the next byte is added to the length. The byte after that is the low byte of
  the distance: ``distance = ((c & 31) << 8 | low) + 1``. The reference copies
  byte by byte from ``distance`` bytes back in the output, so it may overlap the
  bytes it writes (a run).

The decoder walks the tokens in one Python loop whose body is one or two C-level
slice copies (a token yields 1-32 literal or 3-264 copied bytes), so it never
touches single bytes in Python. A fully vectorised numpy decoder (pointer
doubling over the token boundaries, then pointer jumping over the back
references) was measured 1.4-4.7x slower on 20k-point clouds, because it makes a
dozen passes over every byte. The encoder is vectorised.
"""

from __future__ import annotations

import numpy as np

from vinelpr.errors import CloudFormatError

#: Longest literal run and longest back reference of the format.
MAX_LITERAL = 32
MAX_REFERENCE = 264
MIN_REFERENCE = 3


class LzfError(CloudFormatError):
    """An LZF stream is truncated or inconsistent."""


def lzf_decompress(data: bytes | bytearray | memoryview, expected_size: int) -> bytes:
    """Decompress an LZF stream that must expand to exactly ``expected_size`` bytes."""
    src = bytes(data)
    size = len(src)
    if expected_size < 0:
        raise LzfError(f"invalid LZF output size {expected_size}")
    if size == 0 and expected_size:
        raise LzfError(f"LZF stream is empty but should expand to {expected_size} bytes")
    out = bytearray()
    i = 0
    try:
        while i < size:
            ctrl = src[i]
            i += 1
            if ctrl < 32:
                end = i + ctrl + 1
                if end > size:
                    raise IndexError
                out += src[i:end]
                i = end
                continue
            length = ctrl >> 5
            if length == 7:
                length += src[i]
                i += 1
            distance = ((ctrl & 31) << 8) + src[i] + 1
            i += 1
            length += 2
            start = len(out) - distance
            if start < 0:
                raise LzfError(
                    f"LZF back reference at output byte {len(out)} points {distance} bytes "
                    "back, before the start of the data"
                )
            if distance >= length:
                out += out[start : start + length]
            else:  # overlapping: the last ``distance`` bytes repeat
                out += (out[start:] * (length // distance + 1))[:length]
    except IndexError:
        raise LzfError(
            "LZF stream is truncated: its last token runs past the end of the data"
        ) from None
    if len(out) != expected_size:
        raise LzfError(f"LZF stream expands to {len(out)} bytes, expected {expected_size}")
    return bytes(out)


def _chunk(starts: np.ndarray, lengths: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Split segments into at most ``limit``-byte pieces of near-equal length."""
    pieces = -(-lengths // limit)
    seg = np.repeat(np.arange(lengths.size), pieces)
    first_piece = np.cumsum(pieces) - pieces
    rank = np.arange(seg.size) - first_piece[seg]
    base = lengths[seg] // pieces[seg]
    extra = lengths[seg] % pieces[seg]
    piece_len = base + (rank < extra)
    piece_start = starts[seg] + rank * base + np.minimum(rank, extra)
    return piece_start, piece_len


def lzf_compress(data: bytes | bytearray | memoryview) -> bytes:
    """Compress ``data`` into a valid LZF stream.

    A simple encoder: runs of four or more equal bytes become a literal byte and
    distance-1 back references; everything else is stored as literal runs. It
    shrinks constant and zero-filled fields, and any LZF decoder (PCL's included)
    reads its output.
    """
    src = np.frombuffer(data, dtype=np.uint8)
    size = src.size
    if size == 0:
        return b""
    same = np.zeros(size + 2, dtype=np.int8)
    same[2 : size + 1] = src[1:] == src[:-1]
    edges = np.diff(same)
    run_start = np.flatnonzero(edges == 1)
    run_end = np.flatnonzero(edges == -1)
    keep = run_end - run_start >= MIN_REFERENCE
    ref_start, ref_end = run_start[keep], run_end[keep]

    lit_seg_start = np.concatenate([[0], ref_end])
    lit_seg_len = np.concatenate([ref_start, [size]]) - lit_seg_start
    nonempty = lit_seg_len > 0
    lit_start, lit_len = _chunk(lit_seg_start[nonempty], lit_seg_len[nonempty], MAX_LITERAL)
    ref_piece_start, ref_len = _chunk(ref_start, ref_end - ref_start, MAX_REFERENCE)

    tok_start = np.concatenate([lit_start, ref_piece_start])
    tok_len = np.concatenate([lit_len, ref_len])
    is_lit = np.concatenate([np.ones(lit_len.size, bool), np.zeros(ref_len.size, bool)])
    order = np.argsort(tok_start, kind="stable")
    tok_start, tok_len, is_lit = tok_start[order], tok_len[order], is_lit[order]

    code = tok_len - 2  # back-reference length field
    enc_len = np.where(is_lit, 1 + tok_len, np.where(code >= 7, 3, 2))
    enc_start = np.cumsum(enc_len) - enc_len
    out = np.zeros(int(enc_len.sum()), dtype=np.uint8)

    lit_enc = enc_start[is_lit]
    lit_src = tok_start[is_lit]
    lit_n = tok_len[is_lit]
    out[lit_enc] = lit_n - 1
    piece = np.repeat(np.arange(lit_n.size), lit_n)
    offset = np.arange(piece.size) - (np.cumsum(lit_n) - lit_n)[piece]
    out[lit_enc[piece] + 1 + offset] = src[lit_src[piece] + offset]

    ref_enc = enc_start[~is_lit]
    ref_code = code[~is_lit]
    long_ref = ref_code >= 7
    # Distance 1 means a zero distance field: the low byte stays 0.
    out[ref_enc] = np.minimum(ref_code, 7) << 5
    out[ref_enc[long_ref] + 1] = ref_code[long_ref] - 7
    return out.tobytes()
