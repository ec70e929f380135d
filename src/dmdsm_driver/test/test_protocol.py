"""Deterministic unit tests of the wire protocol: every field, both CRCs, limits, parser rules."""

import struct
import zlib

import numpy as np
import pytest

from dmdsm_driver import protocol
from dmdsm_driver.protocol import (
    DEFAULT_ADC_SCALE,
    FRAME_OVERHEAD,
    HEADER_LEN,
    MAX_SAMPLES,
    SYNC,
    Frame,
    FrameParser,
    ProtocolError,
    SequenceTracker,
    decode_frame,
    encode_frame,
    frame_length,
    quantize,
)


def make_frame(seq: int = 7, n: int = 5, **kw) -> Frame:
    args = dict(seq=seq, stamp_ns=1_700_000_000_123_456_789, sample_rate=40e6,
                adc_scale=DEFAULT_ADC_SCALE,
                samples=np.array([0, 1, -1, 32767, -32768][:n] + list(range(n - 5)), np.int16),
                stage_x=0.043, stage_y=-0.0125, stage_z=0.18, turntable=3.141592653589793,
                scan_id=2, flags=protocol.FLAG_ENCODERS_VALID | protocol.FLAG_SIMULATED)
    args.update(kw)
    return Frame(**args)


def test_constants():
    assert bytes([0xA5, 0x5A, 0x44, 0x4D]) == SYNC
    assert HEADER_LEN == 80
    assert FRAME_OVERHEAD == 84
    assert frame_length(4096) == 84 + 8192
    assert np.float32(DEFAULT_ADC_SCALE) == DEFAULT_ADC_SCALE == 2.5 / 32768


def test_every_field_at_its_documented_offset():
    f = make_frame()
    b = encode_frame(f)
    assert len(b) == 84 + 2 * 5
    assert b[0:4] == SYNC
    assert b[4] == 1  # version
    assert b[5] == 0x03  # flags
    assert struct.unpack_from("<H", b, 6)[0] == 80
    assert struct.unpack_from("<Q", b, 8)[0] == 7
    assert struct.unpack_from("<Q", b, 16)[0] == 1_700_000_000_123_456_789
    assert struct.unpack_from("<d", b, 24)[0] == 40e6
    assert struct.unpack_from("<f", b, 32)[0] == DEFAULT_ADC_SCALE
    assert struct.unpack_from("<I", b, 36)[0] == 5
    assert struct.unpack_from("<4d", b, 40) == (0.043, -0.0125, 0.18, 3.141592653589793)
    assert struct.unpack_from("<I", b, 72)[0] == 2
    assert struct.unpack_from("<5h", b, 80) == (0, 1, -1, 32767, -32768)


def test_header_crc_and_frame_crc_spans():
    b = encode_frame(make_frame())
    assert struct.unpack_from("<I", b, 76)[0] == zlib.crc32(b[0:76])
    assert struct.unpack_from("<I", b, len(b) - 4)[0] == zlib.crc32(b[0:len(b) - 4])
    # the frame CRC covers the header CRC too: header + payload = bytes [0, 80 + 2n)
    assert len(b) - 4 == 80 + 2 * 5


def test_golden_vector():
    """A fixed frame's bytes (also printed in docs/protocol.md §6)."""
    f = Frame(seq=1, stamp_ns=2, sample_rate=40e6, adc_scale=DEFAULT_ADC_SCALE,
              samples=np.array([1, -2], np.int16), stage_x=0.0, stage_y=0.0, stage_z=0.0,
              turntable=0.0, scan_id=3, flags=1)
    b = encode_frame(f)
    assert b.hex() == GOLDEN_HEX
    assert decode_frame(b) == f


GOLDEN_HEX = (
    "a55a444d" "01" "01" "5000"  # sync, version 1, flags 0x01, header_len 80
    "0100000000000000"  # seq 1
    "0200000000000000"  # stamp_ns 2
    "00000000d0128341"  # sample_rate 40e6
    "0000a038"  # adc_scale 2.5 / 32768
    "02000000"  # n_samples 2
    + "00" * 32  # stage x, y, z, turntable = 0.0
    + "03000000"  # scan_id 3
    "08ec159e"  # header CRC
    "0100" "feff"  # samples 1, -2
    "b29ba37a"  # frame CRC
)


def test_roundtrip_and_voltage():
    f = make_frame()
    g = decode_frame(encode_frame(f))
    assert g == f
    assert g.samples.dtype == np.int16
    v = g.voltage()
    assert v.dtype == np.float32
    np.testing.assert_array_equal(v, f.samples.astype(np.float32) * np.float32(DEFAULT_ADC_SCALE))
    assert v[3] == pytest.approx(2.5 * 32767 / 32768)
    np.testing.assert_array_equal(g.encoders, [0.043, -0.0125, 0.18, 3.141592653589793])


def test_encode_rejects_bad_fields():
    with pytest.raises(ValueError):
        encode_frame(make_frame(samples=np.zeros(0, np.int16)))
    with pytest.raises(ValueError):
        encode_frame(make_frame(samples=np.zeros(MAX_SAMPLES + 1, np.int16)))
    with pytest.raises(ValueError):
        encode_frame(make_frame(samples=np.array([40000])))
    with pytest.raises(ValueError):
        encode_frame(make_frame(samples=np.zeros(3, np.float32)))
    with pytest.raises(ValueError):
        encode_frame(make_frame(seq=-1))
    with pytest.raises(ValueError):
        encode_frame(make_frame(seq=2**64))
    with pytest.raises(ValueError):
        encode_frame(make_frame(scan_id=2**32))
    with pytest.raises(ValueError):
        encode_frame(make_frame(sample_rate=float("nan")))
    with pytest.raises(ValueError):
        encode_frame(make_frame(adc_scale=0.0))
    # int32 arrays in range are accepted and converted
    assert decode_frame(encode_frame(make_frame(samples=np.array([1, 2, 3])))).n_samples == 3


def test_decode_frame_errors():
    b = encode_frame(make_frame())
    for bad in (b[:-1], b + b"\0", b"\0" + b[1:], b[:50]):
        with pytest.raises(ProtocolError):
            decode_frame(bad)
    flipped = bytearray(b)
    flipped[90] ^= 0x10
    with pytest.raises(ProtocolError, match="CRC"):
        decode_frame(bytes(flipped))


def test_parser_simple_stream_in_one_and_bytewise():
    frames = [make_frame(seq=k, n=5 + k) for k in range(6)]
    stream = b"".join(encode_frame(f) for f in frames)
    p = FrameParser()
    assert p.feed(stream) == frames
    q = FrameParser()
    out = []
    for k in range(len(stream)):
        out += q.feed(stream[k:k + 1])
    assert out == frames
    assert p.stats == q.stats
    assert p.stats.frames_ok == 6 and p.stats.garbage_bytes == 0 and p.stats.resyncs == 0


def test_absurd_length_rejected_before_allocation():
    b = bytearray(encode_frame(make_frame()))
    struct.pack_into("<I", b, 36, 0xFFFFFFF0)
    good = encode_frame(make_frame(seq=8))
    p = FrameParser()
    out = p.feed(bytes(b[:HEADER_LEN + 3]))
    assert out == [] and p.bad_length == 1
    assert p.buffered < HEADER_LEN  # nothing waits for 8 GB to arrive
    out = p.feed(bytes(b[HEADER_LEN + 3:]) + good)
    assert out == [make_frame(seq=8)]
    assert p.stats.bad_length == 1 and p.stats.resyncs == 1
    assert p.stats.garbage_bytes == len(b)
    # zero samples is a bad length too
    struct.pack_into("<I", b, 36, 0)
    p = FrameParser()
    p.feed(bytes(b[:HEADER_LEN + 3]))
    assert p.bad_length == 1


def test_max_samples_parameter():
    f = make_frame(samples=np.zeros(100, np.int16))
    p = FrameParser(max_samples=99)
    assert p.feed(encode_frame(f)) == [] and p.bad_length == 1
    assert FrameParser(max_samples=100).feed(encode_frame(f)) == [f]


def test_crc_error_resumes_at_sync_plus_one():
    """A frame whose length field was corrupted (header CRC recomputed, so only the frame CRC
    can catch it) claims more bytes than it has: the good frames it overlaps still come out."""
    a, b, c = (make_frame(seq=k, n=40) for k in range(3))
    bad = bytearray(encode_frame(a))
    struct.pack_into("<I", bad, 36, 200)  # claims 200 samples, has 40
    struct.pack_into("<I", bad, 76, zlib.crc32(bytes(bad[:76])))
    stream = bytes(bad) + encode_frame(b) + encode_frame(c) + encode_frame(make_frame(3, n=200))
    p = FrameParser()
    out = p.feed(stream) + p.flush()
    assert [f.seq for f in out] == [1, 2, 3]
    # a following sync word inside its claimed extent: counted as truncated, not as CRC error
    assert p.truncated == 1 and p.crc_errors == 0


def test_crc_error_counted():
    a, b = make_frame(seq=1), make_frame(seq=2)
    bad = bytearray(encode_frame(a))
    bad[-6] ^= 0x01
    p = FrameParser()
    assert p.feed(bytes(bad) + encode_frame(b)) == [b]
    assert p.stats.crc_errors == 1 and p.stats.resyncs == 1
    assert p.stats.garbage_bytes == len(bad)


def test_header_corruption_counted_as_bad_header():
    bad = bytearray(encode_frame(make_frame(seq=1)))
    bad[20] ^= 0x80  # inside stamp_ns: header CRC fails
    p = FrameParser()
    assert p.feed(bytes(bad) + encode_frame(make_frame(seq=2))) == [make_frame(seq=2)]
    assert p.stats.bad_header == 1 and p.stats.crc_errors == 0


@pytest.mark.parametrize("cut", [4, 5, 40, 79, 80, 81, 90, 93])
def test_truncated_by_next_frame(cut):
    a, b = make_frame(seq=1, n=5), make_frame(seq=2, n=5)
    ea = encode_frame(a)
    assert len(ea) == 94
    p = FrameParser()
    out = p.feed(ea[:cut] + encode_frame(b)) + p.flush()
    assert out == [b]
    assert p.stats.truncated == 1, p.stats
    assert p.stats.crc_errors == p.stats.bad_header == p.stats.bad_length == 0
    assert p.stats.garbage_bytes == cut and p.stats.resyncs == 1


@pytest.mark.parametrize("cut", [4, 50, 80, 93])
def test_truncated_by_flush(cut):
    ea = encode_frame(make_frame())
    p = FrameParser()
    assert p.feed(ea[:cut]) == []
    assert p.truncated == 0
    assert p.flush() == []
    assert p.truncated == 1 and p.garbage_bytes == cut and p.buffered == 0


def test_flush_emits_complete_frames_behind_a_truncated_candidate():
    a, b = make_frame(seq=1, n=80), make_frame(seq=2, n=5)
    stream = encode_frame(a)[:100] + encode_frame(b)  # a claims 244 bytes, b ends at 194
    p = FrameParser()
    assert p.feed(stream) == []  # still waiting for a's 164 bytes... b is inside
    assert p.flush() == [b]
    assert p.truncated == 1


def test_partial_sync_at_chunk_edges_and_garbage():
    f = make_frame()
    e = encode_frame(f)
    stream = b"\xa5\x5a\x44" + b"\xa5" + e + b"\xa5\x5a" + e
    p = FrameParser()
    out = []
    for k in range(0, len(stream), 3):
        out += p.feed(stream[k:k + 3])
    assert out == [f, f]
    assert p.garbage_bytes == 6 and p.resyncs == 2


def test_feed_never_raises_on_odd_inputs():
    p = FrameParser()
    for junk in (b"", SYNC, SYNC * 40, SYNC + b"\x01\x01\x50\x00" + b"\xff" * 200, bytes(5000),
                 bytearray(b"\xa5" * 1000), memoryview(b"abc")):
        assert p.feed(junk) == []
    p.flush()
    assert p.buffered == 0


def test_quantize():
    v = np.array([0.0, DEFAULT_ADC_SCALE * 1.4, -2.5, 2.5, 3.0, -9.0, np.nan], np.float32)
    s, clipped = quantize(v)
    assert s.dtype == np.int16
    np.testing.assert_array_equal(s, [0, 1, -32768, 32767, 32767, -32768, 0])
    assert clipped == 4  # 2.5 V (= 32768 LSB), 3.0, -9.0, NaN; -2.5 V is exactly -32768


def test_sequence_tracker():
    t = SequenceTracker()
    lost = [t.update(s) for s in [5, 6, 7, 9, 10, 14, 14, 0, 1]]
    assert lost == [0, 0, 0, 1, 0, 3, 0, 0, 0]
    assert (t.gaps, t.lost, t.duplicates, t.restarts, t.received) == (2, 4, 1, 1, 9)
    assert t.last == 1
