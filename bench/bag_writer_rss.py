"""The bag writer's own memory against the bytes written, with and without splitting.

    python bench/bag_writer_rss.py [--gb 3] [--split-mb 1024] [--chunk 18]

Writes ``--gb`` GiB of 16.5 KB messages (a RawScan's size) into a scratch bag under
``out/bench/`` with ``BagWriter`` as recorder_node does (uncompressed, a chunk closed every
``--chunk`` messages: ~0.3 MB, as the soak's bag made 18.5 chunks/s at ~16 MB/s), once
without splitting and once split every ``--split-mb`` MiB, handing free heap back as the
nodes do; prints the RSS against GiB written. rosbags' writer keeps one chunk-index record
per chunk in memory until its file is closed. A diagnostic: nothing goes to results.json.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import CACHE, arg_parser, rss_mb  # noqa: E402


def run(gb: float, split_bytes: int, chunk: int) -> list[tuple[float, float, int]]:
    from dmdsm_common.memory import release_free_memory
    from dmdsm_driver.bag import BagWriter

    out = CACHE / 'bag_writer_rss'
    shutil.rmtree(out, ignore_errors=True)
    data = os.urandom(16_500)
    n = int(gb * 2**30 / len(data))
    rows = []
    with BagWriter(out, compress=False, flush_period_s=1e9, max_file_bytes=split_bytes) as w:
        w.add_topic('/dmdsm/raw', 'dmdsm_msgs/msg/RawScan')
        for i in range(n):
            w.write('/dmdsm/raw', 1_000_000 * i, data)
            if i % chunk == chunk - 1:
                w.flush(metadata=None)
            if i % 20_000 == 0 or i == n - 1:
                release_free_memory()
                rows.append((i * len(data) / 2**30, rss_mb(os.getpid()), len(w.files)))
    shutil.rmtree(out, ignore_errors=True)
    return rows


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--gb', type=float, default=3.0, help='GiB to write per run')
    ap.add_argument('--split-mb', type=float, default=1024.0, help='split size [MiB]')
    ap.add_argument('--chunk', type=int, default=18, help='messages per chunk')
    args = ap.parse_args()
    for label, split in (('no split', 0), (f'split {args.split_mb:g} MiB',
                                           int(args.split_mb * 2**20))):
        rows = run(args.gb, split, args.chunk)
        print(f'{label}: ' + ', '.join(f'{g:.2f} GiB {r:.1f} MB ({f})' for g, r, f in rows[::3]))
        peak = max(r for _, r, _ in rows)
        print(f'{label}: RSS {rows[0][1]:.1f} -> {rows[-1][1]:.1f} MB (max {peak:.1f}) '
              f'over {rows[-1][0]:.2f} GiB, {rows[-1][2]} file(s)', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
