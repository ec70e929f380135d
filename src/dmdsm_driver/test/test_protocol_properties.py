"""Property-based tests of the streaming parser (hypothesis).

Streams of valid frames interleaved with garbage, truncations, bit flips and corrupt length
fields. Properties: the parser never raises; exactly the intact frames come out, in order (so
no invalid frame ever comes out); arbitrary chunking gives the same frames and counters; with
"clean" faults every counter equals the number of injected faults.
"""

import os
import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dmdsm_driver.protocol import (
    HEADER_LEN,
    SYNC,
    Frame,
    FrameParser,
    decode_frame,
    encode_frame,
)

MAX_N = 40  # samples per generated frame (small frames keep the tests fast)
PARSER_MAX = 64  # the parser's max_samples in these tests
EXAMPLES = int(os.environ.get('DMDSM_HYPOTHESIS_EXAMPLES', '60'))  # raise for a thorough run
SETTINGS = settings(max_examples=EXAMPLES, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

u64 = st.integers(0, 2**64 - 1)
floats_any = st.floats(allow_nan=True, allow_infinity=True)
frames = st.builds(
    Frame,
    seq=u64,
    stamp_ns=u64,
    sample_rate=st.floats(min_value=1e-6, max_value=1e12),
    adc_scale=st.floats(min_value=2.0**-30, max_value=1024.0, width=32),
    samples=arrays(np.int16, st.integers(1, MAX_N)),
    stage_x=floats_any,
    stage_y=floats_any,
    stage_z=floats_any,
    turntable=floats_any,
    scan_id=st.integers(0, 2**32 - 1),
    flags=st.integers(0, 255),
)
clean_garbage = st.binary(max_size=40).map(lambda b: b.replace(SYNC[:1], b"\x00"))


def sync_rich_garbage() -> st.SearchStrategy[bytes]:
    """Arbitrary bytes with sync words and header-like prefixes sprinkled in."""
    piece = st.one_of(st.binary(max_size=30), st.just(SYNC), st.just(SYNC + b"\x01"),
                      st.just(SYNC + b"\x01\x00\x50\x00"), st.just(SYNC[:2]), st.just(SYNC[:3]))
    return st.lists(piece, max_size=6).map(b"".join)


def parse_all(stream: bytes, cuts: list[int] | None = None, max_samples: int = PARSER_MAX):
    p = FrameParser(max_samples=max_samples)
    out: list[Frame] = []
    if cuts is None:
        out += p.feed(stream)
    else:
        edges = [0] + sorted(c % (len(stream) + 1) for c in cuts) + [len(stream)]
        for a, b in zip(edges[:-1], edges[1:]):
            out += p.feed(stream[a:b])
    out += p.flush()
    return out, p


def test_roundtrip_example():
    f = Frame(seq=1, stamp_ns=2, sample_rate=3.0, adc_scale=0.5,
              samples=np.arange(3, dtype=np.int16))
    assert decode_frame(encode_frame(f)) == f


@SETTINGS
@given(frames)
def test_roundtrip(f):
    assert decode_frame(encode_frame(f)) == f


# --- arbitrary corruption -------------------------------------------------------------------

@st.composite
def corrupted_streams(draw):
    """Returns (stream, intact frames in order)."""
    pieces: list[bytes] = []
    intact: list[Frame] = []
    for _ in range(draw(st.integers(0, 8))):
        if draw(st.booleans()):
            pieces.append(draw(st.one_of(sync_rich_garbage(), st.binary(max_size=60))))
        f = draw(frames)
        b = bytearray(encode_frame(f))
        op = draw(st.sampled_from(["ok", "ok", "flip", "truncate", "length"]))
        if op == "ok":
            intact.append(f)
        elif op == "flip":
            for _ in range(draw(st.integers(1, 3))):
                pos = draw(st.integers(0, len(b) - 1))
                b[pos] ^= 1 << draw(st.integers(0, 7))
            if bytes(b) == encode_frame(f):  # flips cancelled out
                intact.append(f)
        elif op == "truncate":
            b = b[:draw(st.integers(0, len(b) - 1))]
        else:
            struct.pack_into("<I", b, 36, draw(st.integers(0, 2**32 - 1)))
            if bytes(b) == encode_frame(f):
                intact.append(f)
        pieces.append(bytes(b))
    if draw(st.booleans()):
        pieces.append(draw(sync_rich_garbage()))
    return b"".join(pieces), intact


@SETTINGS
@given(corrupted_streams())
def test_exactly_the_intact_frames_come_out(case):
    stream, intact = case
    out, p = parse_all(stream, max_samples=PARSER_MAX)
    assert out == intact
    s = p.stats
    assert s.frames_ok == len(intact)
    assert s.bytes_fed == len(stream)
    assert p.buffered == 0
    assert s.garbage_bytes == len(stream) - sum(len(encode_frame(f)) for f in intact)


@SETTINGS
@given(corrupted_streams(), st.lists(st.integers(0, 10**6), max_size=12))
def test_chunking_does_not_matter(case, cuts):
    stream, _ = case
    whole, p_whole = parse_all(stream)
    chunked, p_chunked = parse_all(stream, cuts)
    assert chunked == whole
    assert p_chunked.stats == p_whole.stats


@settings(max_examples=max(10, EXAMPLES // 5), deadline=None)
@given(corrupted_streams())
def test_byte_by_byte_equals_whole(case):
    stream, _ = case
    whole, p_whole = parse_all(stream)
    bytewise, p_bytewise = parse_all(stream, list(range(len(stream))))
    assert bytewise == whole and p_bytewise.stats == p_whole.stats


@SETTINGS
@given(st.binary(max_size=3000))
def test_never_raises_on_random_bytes(data):
    out, p = parse_all(data)
    assert out == []  # random bytes never make a valid frame
    assert p.stats.garbage_bytes == len(data)


# --- clean faults: exact counters -------------------------------------------------------------

@st.composite
def clean_fault_streams(draw):
    """Faults the parser can classify exactly (as the virtual device injects them).

    Returns (stream, intact frames, expected stats as dict)."""
    n = draw(st.integers(1, 10))
    fault = [draw(st.sampled_from(["ok", "ok", "crc", "truncate", "length"])) for _ in range(n)]
    garbage = [draw(st.one_of(st.just(b""), clean_garbage)) for _ in range(n)]
    pieces: list[bytes] = []
    intact: list[Frame] = []
    exp = dict(frames_ok=0, crc_errors=0, truncated=0, bad_length=0, bad_header=0, resyncs=0)
    limit = None  # the next sync word must start before this offset after a truncated frame
    dirty = False
    for k in range(n):
        g = garbage[k]
        if limit is not None:
            g = g[:max(0, limit - 1)]
        pieces.append(g)
        dirty |= bool(g)
        f = draw(frames)
        b = bytearray(encode_frame(f))
        limit = None
        if fault[k] == "ok":
            intact.append(f)
            exp["frames_ok"] += 1
            exp["resyncs"] += dirty
            dirty = False
        elif fault[k] == "crc":
            pos = draw(st.integers(HEADER_LEN, len(b) - 1))
            b[pos] ^= 1 << draw(st.integers(0, 7))
            exp["crc_errors"] += 1
        elif fault[k] == "truncate":
            cut = draw(st.integers(len(SYNC), len(b) - 1))
            limit = (HEADER_LEN if cut < HEADER_LEN else len(b)) - cut
            b = b[:cut]
            exp["truncated"] += 1
        else:
            struct.pack_into("<I", b, 36, draw(st.one_of(st.just(0),
                                                          st.integers(PARSER_MAX + 1, 2**32 - 1))))
            exp["bad_length"] += 1
        dirty |= fault[k] != "ok"
        pieces.append(bytes(b))
    if limit is None:
        pieces.append(draw(st.one_of(st.just(b""), clean_garbage)))
    stream = b"".join(pieces)
    exp["garbage_bytes"] = len(stream) - sum(len(encode_frame(f)) for f in intact)
    return stream, intact, exp


@SETTINGS
@given(clean_fault_streams(), st.lists(st.integers(0, 10**6), max_size=8))
def test_counters_equal_injected_faults(case, cuts):
    stream, intact, exp = case
    out, p = parse_all(stream, cuts)
    assert out == intact
    got = {k: getattr(p.stats, k) for k in exp}
    assert got == exp


def test_sync_inside_payload_is_harmless():
    """Samples that spell the sync word (and even a whole frame) inside a payload."""
    inner = encode_frame(Frame(seq=9, stamp_ns=0, sample_rate=1.0, adc_scale=1.0,
                               samples=np.zeros(2, np.int16)))
    pad = inner + b"\0" * (len(inner) % 2)
    outer = Frame(seq=1, stamp_ns=0, sample_rate=1.0, adc_scale=1.0,
                  samples=np.frombuffer(SYNC * 3 + pad, np.int16).copy())
    stream = encode_frame(outer) * 3
    out, p = parse_all(stream)
    assert out == [outer] * 3
    assert p.stats.garbage_bytes == 0
