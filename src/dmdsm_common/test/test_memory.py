"""dmdsm_common.memory: the heap a drained backlog freed goes back to the OS."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from dmdsm_common.memory import BacklogTrim


def test_trims_once_per_backlog_and_never_while_keeping_up() -> None:
    """One trim after the queue held more than the threshold and then emptied; none for a
    queue that never went above it, none while a backlog is still draining."""
    calls: list[int] = []
    t = BacklogTrim(threshold=1000, trim=lambda: calls.append(1) or True)
    seen = [t.note(q) for q in (0, 5, 1000, 0, 3, 0)]
    assert not any(seen) and calls == []           # 1000 is not above the threshold
    seen = [t.note(q) for q in (1001, 800, 3, 0, 0, 0)]
    assert seen == [False, False, False, True, False, False] and len(calls) == 1
    seen = [t.note(q) for q in (5000, 0)]
    assert seen == [False, True] and len(calls) == 2 and t.trims == 2


def test_threshold_must_be_positive() -> None:
    with pytest.raises(ValueError, match='threshold'):
        BacklogTrim(threshold=0)


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc malloc_trim')
def test_release_free_memory_lowers_rss_of_a_fragmented_heap() -> None:
    """In a fresh interpreter: 20 000 blocks of 16 KB (a RawScan's size), every 64th kept
    alive so the freed ones cannot be trimmed from the heap's top; after del the RSS stays
    (glibc keeps the pages), after release_free_memory() it falls by most of the 300 MB."""
    code = textwrap.dedent('''
        from dmdsm_common.memory import release_free_memory
        def rss_mb():
            with open('/proc/self/status') as f:
                for line in f:
                    if line.startswith('VmRSS'):
                        return int(line.split()[1]) / 1024
        blocks = [bytes(16384) for _ in range(20000)]
        keep = blocks[::64]
        del blocks
        before = rss_mb()
        released = release_free_memory()
        print(before, rss_mb(), released, len(keep))
    ''')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    before, after, released = float(out[0]), float(out[1]), out[2] == 'True'
    assert before > 250.0, before                  # the freed blocks still resident
    assert released and before - after > 200.0, (before, after)
