"""Bag module: writer/reader round trip, offered QoS, provisional metadata, crash recovery and
clear errors for bad bags. No DDS involved (real MCAP files, rosbags and mcap readers)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability

from dmdsm_driver import bag as bagmod
from dmdsm_driver.bag import BagError, BagReader, BagWriter

STRING = 'std_msgs/msg/String'


def _string(text: str) -> bytes:
    return bagmod.serialize(bagmod.typestore().types[STRING](data=text), STRING)


def _write_bag(path: Path, n: int = 200, close: bool = True, flush_every: int = 0,
               **kwargs: float) -> BagWriter:
    """A bag of three topics; ``flush_every``: close a chunk every that many rounds (the
    chunks a recorder's periodic flush makes), ``kwargs`` for BagWriter."""
    w = BagWriter(path, **kwargs)
    w.add_topic('/a', STRING)
    w.add_topic('/latched', STRING, [bagmod.LATCHED])
    w.add_topic('/be', STRING, [bagmod.qos(reliable=False, keep_all=False, depth=5)])
    for i in range(n):
        w.write('/a', 1_000_000 * i + 5, _string(f'a{i}' * 50))
        if i % 50 == 0:
            w.write('/latched', 1_000_000 * i + 6, _string(f'l{i}'))
        if i % 2 == 0:
            w.write('/be', 1_000_000 * i + 7, _string(f'b{i}'))
        if flush_every and i % flush_every == flush_every - 1:
            w.flush(metadata=None)
    if close:
        w.close()
    return w


def _mcap_messages(path: Path) -> list[tuple[str, int, str]]:
    """(topic, log time, data) of every message through the mcap library, file by file in
    metadata.yaml's order (the library reads one file)."""
    out = []
    for name in bagmod._read_metadata(path)['relative_file_paths']:
        with (path / name).open('rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            out += [(ch.topic, msg.log_time, dec.data)
                    for _, ch, msg, dec in reader.iter_decoded_messages(log_time_order=True)]
    return out


def _rosbags_messages(path: Path) -> list[tuple[str, int, str]]:
    with AnyReader([path], default_typestore=bagmod.typestore()) as r:
        return [(c.topic, t, r.deserialize(d, c.msgtype).data) for c, t, d in r.messages()]


def _expected(n: int) -> list[tuple[str, int, str]]:
    out = []
    for i in range(n):
        out.append(('/a', 1_000_000 * i + 5, f'a{i}' * 50))
        if i % 50 == 0:
            out.append(('/latched', 1_000_000 * i + 6, f'l{i}'))
        if i % 2 == 0:
            out.append(('/be', 1_000_000 * i + 7, f'b{i}'))
    return out


def test_round_trip_and_offered_qos(tmp_path):
    path = tmp_path / 'bag'
    _write_bag(path)
    assert bagmod.bag_problems(path) == []
    with BagReader(path) as b:
        topics = b.topics
        assert {t: i.count for t, i in topics.items()} == {'/a': 200, '/latched': 4, '/be': 100}
        lat = topics['/latched'].offered_qos[0]
        assert lat.durability == QosDurability.TRANSIENT_LOCAL
        assert lat.history == QosHistory.KEEP_LAST and lat.depth == 1
        be = topics['/be'].offered_qos[0]
        assert be.reliability == QosReliability.BEST_EFFORT and be.depth == 5
        a = topics['/a'].offered_qos[0]
        assert a.reliability == QosReliability.RELIABLE and a.history == QosHistory.KEEP_ALL
        assert topics['/a'].rihs01 == bagmod.typestore().hash_rihs01(STRING)
        recs = list(b.records())
        assert b.message_count == 304 and b.start_ns == 5 and b.end_ns == 199_000_005
    assert [(r.topic, r.t_ns, bagmod.deserialize(r.data, STRING).data) for r in recs] \
        == _expected(200)
    assert _mcap_messages(path) == _expected(200)
    assert _rosbags_messages(path) == _expected(200)


def test_chunks_are_zstd_at_the_module_level(tmp_path):
    """Chunks are zstd-compressed at ``ZSTD_LEVEL`` (not rosbags' default), and both readers
    still read them."""
    path = tmp_path / 'bag'
    _write_bag(path)
    mcap = next(path.glob('*.mcap'))
    data = mcap.read_bytes()
    with mcap.open('rb') as f:
        scan = bagmod._scan_mcap(f, len(data))
    assert scan.chunks and all(c.compression == 'zstd' for c in scan.chunks)
    zstd = bagmod._zstd()
    for c in scan.chunks:
        stored = data[c.start + c.length - c.compressed_size:c.start + c.length]
        payload = zstd.decompress(stored)
        assert len(payload) == c.uncompressed_size
        assert zstd.compress(payload, level=bagmod.ZSTD_LEVEL) == stored
        assert zstd.compress(payload, level=3) != stored  # the level is really set
    assert _mcap_messages(path) == _rosbags_messages(path) == _expected(200)


def test_provisional_metadata_while_open(tmp_path):
    path = tmp_path / 'bag'
    w = _write_bag(path, n=120, close=False)
    w.flush()
    assert any('provisional' in p for p in bagmod.bag_problems(path))
    meta = bagmod._read_metadata(path)
    assert meta['custom_data'][bagmod.PROVISIONAL_KEY] == 'true'
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    assert counts == {'/a': 120, '/latched': 3, '/be': 60}
    w.close()
    assert bagmod.bag_problems(path) == []


def _counts(path):
    meta = bagmod._read_metadata(path)
    return {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']}


def test_periodic_flush_refreshes_metadata_at_most_every_period(tmp_path, monkeypatch):
    path = tmp_path / 'bag'
    w = _write_bag(path, n=120, close=False)
    w.flush()  # explicit: always
    assert _counts(path)['/a'] == 120
    monkeypatch.setattr(bagmod, 'METADATA_PERIOD_S', 1e9)
    for i in range(10):
        w.write('/a', 10**12 + i, b'x' * 10)
    w.flush(metadata=None)  # periodic, within the period: the chunk goes out, not the YAML
    assert _counts(path)['/a'] == 120
    assert w.counts['/a'] == 130
    monkeypatch.setattr(bagmod, 'METADATA_PERIOD_S', 0.0)
    w.write('/a', 2 * 10**12, b'x' * 10)
    w.flush(metadata=None)  # periodic, period over
    assert _counts(path)['/a'] == 131
    w.close()
    assert _counts(path)['/a'] == 131 and bagmod.bag_problems(path) == []


KILLED_WRITER = textwrap.dedent('''
    import os, sys
    sys.path[:0] = {paths!r}
    from test_bag import _write_bag
    from pathlib import Path
    w = _write_bag(Path({path!r}), n=300, close=False)
    w.flush()                       # what the recorder's timer does
    for i in range(300, 330):       # a pending chunk that never reaches the disk
        w.write('/a', 1_000_000 * i + 5, b'x' * 100)
    os._exit(0)                     # no close: like SIGKILL
''')


def test_killed_writer_is_recovered(tmp_path):
    path = tmp_path / 'bag'
    code = KILLED_WRITER.format(paths=[str(Path(__file__).parent), *sys.path],
                                path=str(path))
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)
    problems = bagmod.bag_problems(path)
    assert any('no MCAP footer' in p for p in problems)
    with pytest.raises(BagError, match='dmdsm recover'):
        BagReader(path)
    lines: list[str] = []
    with BagReader(path, recover=True, log=lines.append) as b:
        assert b.recovery is not None and b.recovery.changed
        assert b.topics['/a'].count == 300
        assert b.topics['/a'].rihs01 == bagmod.typestore().hash_rihs01(STRING)
        assert b.topics['/latched'].offered_qos[0].durability == QosDurability.TRANSIENT_LOCAL
    assert len(lines) == 1 and 'recovered bag' in lines[0]
    assert bagmod.bag_problems(path) == []
    assert _rosbags_messages(path) == _expected(300)
    assert _mcap_messages(path) == _expected(300)
    # recovering again changes nothing
    assert not bagmod.recover(path).changed


def _file_entries(path: Path) -> list[tuple[str, int, int, int]]:
    """(name, start, duration, count) of each ``files`` entry of metadata.yaml."""
    return [(f['path'], f['starting_time']['nanoseconds_since_epoch'],
             f['duration']['nanoseconds'], f['message_count'])
            for f in bagmod._read_metadata(path)['files']]


def _per_file(expected: list[tuple[str, int, str]], path: Path) -> list[tuple[int, int, int]]:
    """(start, duration, count) per .mcap file as the mcap library reads each file alone."""
    out = []
    for name, *_ in _file_entries(path):
        with (path / name).open('rb') as f:
            stats = make_reader(f).get_summary().statistics
        out.append((stats.message_start_time, stats.message_end_time - stats.message_start_time,
                    stats.message_count))
    assert sum(n for *_, n in out) == len(expected)
    return out


def test_split_by_size_gives_one_bag_of_complete_files(tmp_path):
    """max_file_bytes: a new file once the current one's chunks on disk reach it; each file
    is complete alone (summary, footer) with every channel; readers see one bag in order;
    metadata.yaml lists the files with their own spans and counts."""
    path = tmp_path / 'bag'
    w = _write_bag(path, n=2000, flush_every=20, compress=False, max_file_bytes=60_000)
    files = [path / name for name in w.files]
    assert len(files) >= 4 and sorted(files) == sorted(path.glob('*.mcap'))
    assert [f.name for f in files[:3]] == ['bag.mcap', 'bag_1.mcap', 'bag_2.mcap']
    assert all(f.stat().st_size >= 60_000 for f in files[:-1])
    assert all(bagmod.mcap_complete(f) for f in files)
    assert bagmod.bag_problems(path) == []
    meta = bagmod._read_metadata(path)
    assert meta['relative_file_paths'] == w.files and meta['message_count'] == 2000 + 40 + 1000
    assert [e[1:] for e in _file_entries(path)] == _per_file(_expected(2000), path)
    assert _rosbags_messages(path) == _expected(2000)
    assert _mcap_messages(path) == _expected(2000)
    with BagReader(path) as b:
        assert b.topics['/a'].count == 2000 and b.topics['/latched'].count == 40
        assert b.topics['/latched'].offered_qos[0].durability == QosDurability.TRANSIENT_LOCAL
    for f in files:  # every file has every channel with its QoS, so it can be read alone
        with f.open('rb') as fh:
            channels = make_reader(fh).get_summary().channels.values()
        assert sorted(c.topic for c in channels) == ['/a', '/be', '/latched']
        assert all(b'offered_qos_profiles' not in c.metadata or c.metadata['offered_qos_profiles']
                   for c in channels)


def test_split_by_duration(tmp_path):
    """max_file_duration_s: each file spans less than the duration (log time)."""
    path = tmp_path / 'bag'
    _write_bag(path, n=1000, max_file_duration_s=0.25)  # log times 1 ms apart: ~1 s
    entries = _file_entries(path)
    assert len(entries) == 4
    assert all(duration < 250_000_000 for _, _, duration, _ in entries)
    assert _rosbags_messages(path) == _expected(1000)


def test_split_limits_are_checked(tmp_path):
    with pytest.raises(ValueError, match='>= 0'):
        BagWriter(tmp_path / 'a', max_file_bytes=-1)
    with pytest.raises(ValueError, match='>= 0'):
        BagWriter(tmp_path / 'b', max_file_duration_s=-0.5)


def test_killed_split_writer_is_recovered_across_its_files(tmp_path):
    """Killed after more than ten files: the closed ones stay as they are, the last is repaired,
    metadata.yaml is rebuilt over all of them (in numeric order: _10 after _9)."""
    path = tmp_path / 'bag'
    w = _write_bag(path, n=3000, close=False, flush_every=20, compress=False,
                    max_file_bytes=30_000)
    w.flush()
    names = w.files
    assert len(names) >= 11                      # '_10' sorts before '_2' as text
    meta = bagmod._read_metadata(path)           # provisional, listing every file so far
    assert meta['relative_file_paths'] == names and meta['custom_data']
    w._writer.storage.bio.close()                # the process dies: no summary, no footer
    problems = bagmod.bag_problems(path)
    assert problems and all(names[-1] in p or 'provisional' in p for p in problems)
    before = {n: (path / n).read_bytes() for n in names[:-1]}
    report = bagmod.recover(path)
    assert report.repaired_files == [names[-1]]
    assert {n: (path / n).read_bytes() for n in names[:-1]} == before
    assert bagmod._read_metadata(path)['relative_file_paths'] == names
    assert _rosbags_messages(path) == _expected(3000)
    assert _mcap_messages(path) == _expected(3000)


def test_split_writer_killed_as_it_started_a_file_is_recovered(tmp_path):
    """Killed between creating its next file and writing into it (seen in CI: a SIGKILLed
    recorder left ``<bag>_2.mcap`` at 0 bytes): the empty last file is removed, the closed ones
    stay as they are, every message of them is readable."""
    path = tmp_path / 'bag'
    w = _write_bag(path, n=600, close=False, flush_every=20, compress=False,
                    max_file_bytes=30_000)
    w.split()                                    # closes the current file complete
    names = w.files
    w._writer.storage.bio.close()                # the process dies before the new file's header
    empty = path / names[-1]
    empty.write_bytes(b'')
    before = {n: (path / n).read_bytes() for n in names[:-1]}
    report = bagmod.recover(path)
    assert report.removed_files == [names[-1]] and not empty.exists()
    assert report.changed and 'removed' in str(report)
    assert {n: (path / n).read_bytes() for n in names[:-1]} == before
    assert bagmod._read_metadata(path)['relative_file_paths'] == names[:-1]
    assert _rosbags_messages(path) == _expected(600)
    assert _mcap_messages(path) == _expected(600)


def test_a_bag_of_one_empty_file_has_nothing_to_recover(tmp_path):
    path = tmp_path / 'bag'
    path.mkdir()
    (path / 'bag.mcap').write_bytes(b'')
    with pytest.raises(BagError, match='empty'):
        bagmod.recover(path)


def test_truncated_mcap(tmp_path):
    path = tmp_path / 'bag'
    w = BagWriter(path, flush_period_s=1e9)
    w.add_topic('/a', STRING)
    for i in range(400):
        w.write('/a', 1000 + i, _string(f'm{i}' * 200))
        if i % 40 == 39:
            w.flush()
    w.close()
    mcap = next(path.glob('*.mcap'))
    size = mcap.stat().st_size
    with mcap.open('r+b') as f:
        f.truncate(size * 6 // 10)      # cut in the middle of a chunk
    with pytest.raises(BagError, match='no MCAP footer'):
        BagReader(path)
    report = bagmod.recover(path)
    assert report.repaired_files == [mcap.name] and report.dropped_bytes > 0  # partial chunk
    got = _rosbags_messages(path)
    n = len(got)
    assert 40 <= n < 400 and n % 40 == 0           # whole chunks survive, in order
    assert got == [('/a', 1000 + i, f'm{i}' * 200) for i in range(n)]
    assert [m[2] for m in _mcap_messages(path)] == [f'm{i}' * 200 for i in range(n)]
    assert 'regenerated metadata.yaml' in str(report)


def test_missing_metadata(tmp_path):
    path = tmp_path / 'bag'
    _write_bag(path, n=60)
    (path / 'metadata.yaml').unlink()
    with pytest.raises(BagError, match='metadata.yaml is missing'):
        BagReader(path)
    report = bagmod.recover(path)
    assert report.metadata_written and not report.repaired_files
    assert _rosbags_messages(path) == _expected(60)
    with BagReader(path) as b:
        assert b.topics['/be'].offered_qos[0].reliability == QosReliability.BEST_EFFORT


def test_bad_bags_give_clear_errors(tmp_path):
    with pytest.raises(BagError, match='no bag at'):
        BagReader(tmp_path / 'nothing')
    f = tmp_path / 'file.mcap'
    f.write_bytes(b'hello')
    with pytest.raises(BagError, match='is a file'):
        BagReader(f)
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='no .mcap file'):
        BagReader(tmp_path / 'empty_dir')
    garbage = tmp_path / 'garbage'
    garbage.mkdir()
    (garbage / 'garbage.mcap').write_bytes(os.urandom(1000))
    with pytest.raises(BagError, match='not closed cleanly'):
        BagReader(garbage)
    with pytest.raises(BagError, match='not an MCAP file'):
        bagmod.recover(garbage)
    empty = tmp_path / 'empty'
    empty.mkdir()
    (empty / 'empty.mcap').write_bytes(b'')
    with pytest.raises(BagError, match='empty'):
        BagReader(empty, recover=True)


def test_existing_output_is_refused(tmp_path):
    (tmp_path / 'bag').mkdir()
    with pytest.raises(BagError, match='exists'):
        BagWriter(tmp_path / 'bag')
