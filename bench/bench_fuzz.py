"""Fuzz the serial frame parser with >= 100 000 generated streams (numpy RNG, seeded).

    python bench/bench_fuzz.py [--quick] [--cases N] [--seed S] [--json OUT]

Each case is a stream of 1-4 valid frames (1-64 int16 samples, random fields including NaN /
Inf encoder floats) with faults drawn per frame: garbage before it (plain bytes or bytes with
sync words and header-like prefixes), one flipped bit (header or payload), truncation, a
corrupt sample count, or none; the stream is fed whole and again in random chunks.
Checked per case (a case fails when any check fails):

* the parser never raises (``feed`` and ``flush``);
* every frame it returns equals one of the frames that were encoded, in stream order
  (no invalid frame ever comes out);
* every frame no fault touched comes out;
* the random chunking gives the same frames and the same counters as the whole stream.

The property tests in ``src/dmdsm_driver/test/test_protocol_properties.py`` (hypothesis, a
few hundred examples in ``make test``) state the same properties; this is the long run.
"""

from __future__ import annotations

import struct
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
if str(ROOT / 'src' / 'dmdsm_driver') not in sys.path:
    sys.path.insert(0, str(ROOT / 'src' / 'dmdsm_driver'))

from bench_util import arg_parser, say, write_fragment  # noqa: E402

from dmdsm_driver.protocol import HEADER_LEN, SYNC, Frame, FrameParser, encode_frame  # noqa: E402

MAX_SAMPLES = 64
FAULTS = ('none', 'garbage', 'sync_garbage', 'bitflip_header', 'bitflip_payload', 'truncate',
          'length')


def _frame(rng: np.random.Generator, seq: int) -> Frame:
    specials = np.array([0.0, np.nan, np.inf, -np.inf, 1e308, -0.0])
    enc = [float(specials[rng.integers(specials.size)]) if rng.random() < 0.1
           else float(rng.normal(0, 0.1)) for _ in range(4)]
    return Frame(seq=seq, stamp_ns=int(rng.integers(0, 2**63)),
                 sample_rate=float(rng.uniform(1e6, 1e8)),
                 adc_scale=float(np.float32(rng.uniform(1e-6, 1e-2))),
                 samples=rng.integers(-2**15, 2**15, int(rng.integers(1, MAX_SAMPLES + 1)),
                                      dtype=np.int16),
                 stage_x=enc[0], stage_y=enc[1], stage_z=enc[2], turntable=enc[3],
                 scan_id=int(rng.integers(0, 2**32)), flags=int(rng.integers(0, 256)))


def _garbage(rng: np.random.Generator, sync_rich: bool) -> bytes:
    if not sync_rich:
        g = rng.integers(0, 256, int(rng.integers(1, 41)), dtype=np.uint8).tobytes()
        return g.replace(SYNC[:1], b'\x00')
    pieces = [rng.integers(0, 256, int(rng.integers(0, 31)), dtype=np.uint8).tobytes(), SYNC,
              SYNC + b'\x01', SYNC[:2], SYNC[:3], SYNC + b'\x01\x00\x50\x00']
    return b''.join(pieces[int(i)] for i in rng.integers(0, len(pieces), int(rng.integers(1, 6))))


def make_case(rng: np.random.Generator) -> tuple[bytes, list[Frame], list[bool]]:
    """(stream, the encoded frames, which of them no fault touched)."""
    frames, intact, parts = [], [], []
    for k in range(int(rng.integers(1, 5))):
        f = _frame(rng, k)
        data = bytearray(encode_frame(f, max_samples=MAX_SAMPLES))
        fault = FAULTS[int(rng.integers(len(FAULTS)))]
        if fault in ('garbage', 'sync_garbage'):
            parts.append(_garbage(rng, fault == 'sync_garbage'))
        elif fault == 'bitflip_header':
            i = int(rng.integers(len(SYNC), HEADER_LEN))
            data[i] ^= 1 << int(rng.integers(8))
        elif fault == 'bitflip_payload':
            i = int(rng.integers(HEADER_LEN, len(data)))
            data[i] ^= 1 << int(rng.integers(8))
        elif fault == 'truncate':
            data = data[:int(rng.integers(1, len(data)))]
        elif fault == 'length':  # the sample count (uint32 at byte 36, as virtual_device)
            bad = [0, int(rng.integers(MAX_SAMPLES + 1, 2**32))][int(rng.integers(2))]
            struct.pack_into('<I', data, 36, bad)
        parts.append(bytes(data))
        frames.append(f)
        intact.append(fault in ('none', 'garbage', 'sync_garbage'))
    # sync-rich garbage may start a candidate that swallows the next frame's first bytes only
    # if its header passes the header CRC, which random bytes do not: the frame after it stays
    # intact (the parser resumes after a rejected candidate's sync word)
    return b''.join(parts), frames, intact


def _parse(stream: bytes, cuts: np.ndarray | None) -> tuple[list[Frame], tuple]:
    p = FrameParser(max_samples=MAX_SAMPLES)
    out: list[Frame] = []
    if cuts is None:
        out += p.feed(stream)
    else:
        prev = 0
        for c in [*cuts.tolist(), len(stream)]:
            out += p.feed(stream[prev:c])
            prev = c
    out += p.flush()
    s = p.stats
    return out, (s.frames_ok, s.crc_errors, s.truncated, s.bad_length, s.bad_header, s.resyncs,
                 s.garbage_bytes)


def check(rng: np.random.Generator) -> str | None:
    """One case; None if every property holds, else what failed."""
    stream, frames, intact = make_case(rng)
    try:
        whole, counters = _parse(stream, None)
        cuts = np.sort(rng.integers(0, len(stream) + 1, int(rng.integers(1, 8))))
        chunked, counters_c = _parse(stream, cuts)
    except Exception as exc:  # noqa: BLE001 - a raise is what we count
        return f'raised {exc!r}'
    j = 0
    for f in whole:  # a subsequence of the encoded frames, in order
        while j < len(frames) and frames[j] != f:
            j += 1
        if j == len(frames):
            return 'returned a frame that was not sent (or out of order)'
        j += 1
    got = {id(g) for g in frames if any(g == f for f in whole)}
    if any(ok and id(f) not in got for f, ok in zip(frames, intact)):
        return 'an intact frame was lost'
    if len(chunked) != len(whole) or any(a != b for a, b in zip(chunked, whole)):
        return 'chunking changed the frames'
    if counters_c != counters:
        return 'chunking changed the counters'
    return None


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--cases', type=int, default=None, help='cases (default 100 000)')
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args()
    n = args.cases or (10_000 if args.quick else 100_000)
    rng = np.random.default_rng(args.seed)
    fails: dict[str, int] = {}
    t = time.perf_counter()
    for i in range(n):
        why = check(rng)
        if why is not None:
            fails[why] = fails.get(why, 0) + 1
        if (i + 1) % 20_000 == 0:
            say(f'fuzz: {i + 1} cases, {sum(fails.values())} failing')
    dt = time.perf_counter() - t
    say(f'fuzz: {n} cases in {dt:.1f} s, failures {fails or "none"}')
    write_fragment(args.json, {'fuzz_cases': n, 'fuzz_failures': sum(fails.values()),
                               'fuzz_failure_kinds': fails, 'fuzz_seconds': dt,
                               'seed': args.seed,
                               'command': f'python bench/bench_fuzz.py --cases {n}'})
    return 0


if __name__ == '__main__':
    sys.exit(main())
