"""dmdsm_common.memory: the heap a drained backlog freed goes back to the OS."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from dmdsm_common.memory import (
    DDS_PROFILES,
    BacklogTrim,
    use_dynamic_dds_history,
)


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


def test_dds_profiles_set_unless_the_user_configured_fast_dds() -> None:
    env: dict[str, str] = {'ROS_DOMAIN_ID': '7'}
    assert use_dynamic_dds_history(env)
    assert env['FASTDDS_DEFAULT_PROFILES_FILE'] == str(DDS_PROFILES)
    assert env['RMW_FASTRTPS_USE_QOS_FROM_XML'] == '1' and env['ROS_DOMAIN_ID'] == '7'
    for key in ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                'RMW_FASTRTPS_USE_QOS_FROM_XML'):
        user = {key: 'theirs'}
        assert not use_dynamic_dds_history(user) and user == {key: 'theirs'}


def test_dds_profiles_file_declares_dynamic_history_for_writers_and_readers() -> None:
    import xml.etree.ElementTree as ET

    root = ET.parse(DDS_PROFILES).getroot()
    ns = {'d': 'http://www.eprosima.com'}
    for tag in ('data_writer', 'data_reader'):
        (prof,) = root.findall(f'd:profiles/d:{tag}', ns)
        assert prof.get('is_default_profile') == 'true'
        assert prof.find('d:historyMemoryPolicy', ns).text == 'DYNAMIC'
    kind = root.find('d:profiles/d:data_writer/d:qos/d:publishMode/d:kind', ns)
    assert kind is not None and kind.text == 'SYNCHRONOUS'


_PROBE = textwrap.dedent('''
    import os
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String
    from dmdsm_common.node import run_node

    class Probe(Node):
        def __init__(self):
            super().__init__('dds_profiles_probe')
            print('PROFILES', os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'), flush=True)
            self.pub = self.create_publisher(String, 'dds_profiles_probe', 10)
            self.sub = self.create_subscription(String, 'dds_profiles_probe', print, 10)
            self.create_timer(0.3, rclpy.shutdown)

    raise SystemExit(run_node(Probe, 'dds_profiles_probe'))
''')


def _run_probe(env_extra: dict[str, str]) -> subprocess.CompletedProcess:
    import os

    env = {k: v for k, v in os.environ.items()
           if k not in ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                        'RMW_FASTRTPS_USE_QOS_FROM_XML')}
    env.update(env_extra)
    return subprocess.run([sys.executable, '-c', _PROBE], check=False, env=env,
                          capture_output=True,
                          text=True, timeout=60)


def test_a_node_process_loads_the_profiles_and_fast_dds_accepts_them(tmp_path) -> None:
    """run_node points Fast DDS at the shipped profiles, which parse without an error; a
    broken copy named by the user's environment is read instead, and Fast DDS says so."""
    ok = _run_probe({})
    assert ok.returncode == 0, ok.stderr
    assert f'PROFILES {DDS_PROFILES}' in ok.stdout
    assert 'XMLPARSER' not in ok.stderr
    bad = tmp_path / 'bad.xml'
    bad.write_text(DDS_PROFILES.read_text().replace('>DYNAMIC<', '>DYNAMIC_NOT<'))
    broken = _run_probe({'FASTDDS_DEFAULT_PROFILES_FILE': str(bad),
                         'RMW_FASTRTPS_USE_QOS_FROM_XML': '1'})
    assert f'PROFILES {bad}' in broken.stdout
    assert 'XMLPARSER' in broken.stderr


def test_periodic_trim_runs_on_the_executor_and_counts_what_released() -> None:
    """attach_periodic_trim: the timer calls the trim each period; only trims that released
    memory are counted on the node's diagnostics."""
    import time

    import rclpy

    from dmdsm_common.diagnostics import Diagnostics
    from dmdsm_common.node import attach_periodic_trim

    results = iter([True, False, True, True, False] + [False] * 100)
    calls: list[float] = []

    def trim() -> bool:
        calls.append(time.monotonic())
        return next(results)

    with rclpy.init():
        node = rclpy.create_node('periodic_trim_test')
        node.diag = Diagnostics(node)
        try:
            attach_periodic_trim(node, period=0.05, trim=trim)
            end = time.monotonic() + 10.0
            while len(calls) < 5 and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.1)
        finally:
            node.destroy_node()
    assert len(calls) >= 5
    # paced by the timer, not a loop: a timer never fires early, so n calls span at least
    # n - 2 periods however late some of them were (the first may be up to one period late)
    assert calls[-1] - calls[0] >= (len(calls) - 2) * 0.05
    # the first five trims: 3 released memory (the counter may have seen a sixth, False)
    assert node.diag.get('memory_trims') == 3


_FREEZE_PROBE = textwrap.dedent('''
    import gc
    import rclpy
    from rclpy.node import Node
    from dmdsm_common.node import run_node

    class Probe(Node):
        def __init__(self):
            super().__init__('gc_freeze_probe')
            print('BUILT', gc.get_freeze_count(), flush=True)
            self.create_timer(0.2, self.report)

        def report(self):
            print('SPINNING', gc.get_freeze_count(), len(gc.get_objects()), flush=True)
            rclpy.shutdown()

    raise SystemExit(run_node(Probe, 'gc_freeze_probe'))
''')


def test_a_node_process_freezes_its_start_up_objects_once_built() -> None:
    """run_node freezes what start-up allocated after the node is built and before it
    spins: nothing is frozen while the node is constructed, tens of thousands of objects
    are once it spins, and the collector then tracks only a small remainder."""
    run = subprocess.run([sys.executable, '-c', _FREEZE_PROBE], check=False,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    lines = {ln.split()[0]: [int(v) for v in ln.split()[1:]] for ln in run.stdout.splitlines()
             if ln.startswith(('BUILT', 'SPINNING'))}
    assert lines['BUILT'] == [0]
    frozen, tracked = lines['SPINNING']
    assert frozen > 10_000  # rclpy, numpy and the dmdsm modules' objects
    assert tracked < frozen / 10


def test_freeze_startup_objects_collects_first_and_reports_the_count() -> None:
    """Garbage that exists at the call is collected, not frozen; the return value is the
    frozen count (in a child interpreter: freezing this one would change other tests)."""
    code = textwrap.dedent('''
        import gc, weakref
        from dmdsm_common.memory import freeze_startup_objects
        class Cyc: pass
        a = Cyc(); a.self = a
        ref = weakref.ref(a)
        del a
        n = freeze_startup_objects()
        print(n == gc.get_freeze_count() > 0, ref() is None)
    ''')
    run = subprocess.run([sys.executable, '-c', code], check=False, capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ['True', 'True']
