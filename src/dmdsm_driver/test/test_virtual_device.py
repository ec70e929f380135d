"""Virtual device pieces in-process: fault spec, deterministic injection vs the parser's
counters, quantisation of a stub batch, the pty port, a threaded device + SerialReader."""

import io
import os
import threading
from types import SimpleNamespace

import numpy as np
import pytest
import serial

from dmdsm_driver.protocol import (
    FLAG_CLIPPED,
    FrameParser,
    encode_frame,
)
from dmdsm_driver.serial_reader import SerialReader
from dmdsm_driver.virtual_device import (
    FaultInjector,
    FaultRule,
    PtyPort,
    PulseSource,
    VirtualDevice,
    parse_faults,
)


def stub_batch(n: int = 7, m: int = 64, seed: int = 0) -> SimpleNamespace:
    """A PulseBatch-like object (only the fields the device uses)."""
    rng = np.random.default_rng(seed)
    volt = (0.2 * rng.standard_normal((n, m))).astype(np.float32)
    volt[3, 5] = 3.0  # clips at 2.5 V full scale
    volt[3, 6] = -2.6
    return SimpleNamespace(
        voltage=volt, sample_rate=40e6, encoders=rng.uniform(-0.1, 0.1, (n, 4)),
        scan_id=np.arange(n) // 3, class_names=['aluminum'], hit=np.arange(n) % 2 == 0,
        label=np.zeros(n, np.uint32), surface_point=rng.uniform(size=(n, 3)),
        tof_oa=np.full(n, 3e-5), tof_us=np.full(n, np.nan), distance=np.full(n, 0.01),
        in_range=np.ones(n, bool))


def test_parse_faults():
    rules = parse_faults('garbage:every=50:bytes=8,crc:every=97,truncate:at=3,'
                         'length:every=173,pause:at=500:ms=300,reopen:at=700')
    assert [r.kind for r in rules] == ['garbage', 'crc', 'truncate', 'length', 'pause',
                                       'reopen']
    assert rules[0].every == 50 and rules[0].nbytes == 8
    assert rules[4].at == 500 and rules[4].ms == 300.0
    assert rules[5].ms == 200.0  # default port absence
    assert parse_faults('') == [] and parse_faults(None) == []
    for bad in ('meteor:every=3', 'crc', 'crc:every=0', 'crc:every=x', 'crc:ms=4',
                'garbage:every=2:bytes=5000', 'pause:at=-1', 'crc:every'):
        with pytest.raises(ValueError):
            parse_faults(bad)


def test_fault_rule_selection():
    r = FaultRule('crc', every=50)
    assert [k for k in range(201) if r.applies(k)] == [50, 100, 150, 200]
    assert [k for k in range(10) if FaultRule('crc', at=0).applies(k)] == [0]


def render_stream(rules, n_frames=600, seed=5, m=40):
    src = PulseSource.from_batch(stub_batch(m=m))
    inj = FaultInjector(rules, seed=seed)
    chunks = []
    for k in range(n_frames):
        plan = inj.plan(k)
        if plan.reopen_ms is not None:
            inj.note_reopen()
        chunks.append(inj.render(plan, encode_frame(src.frame(k, k, 1000 * k))))
    return b''.join(chunks), inj


def test_injected_stream_gives_exactly_the_expected_counters():
    rules = parse_faults('garbage:every=5:bytes=20,crc:every=7,truncate:every=11,'
                         'length:every=13,garbage:every=17:bytes=1024')
    stream, inj = render_stream(rules)
    p = FrameParser()
    out = []
    for a in range(0, len(stream), 777):  # arbitrary chunking
        out += p.feed(stream[a:a + 777])
    out += p.flush()
    exp = inj.report()['expected']
    got = {k: getattr(p.stats, k) for k in exp if hasattr(p.stats, k)}
    got['frames'] = p.stats.frames_ok
    assert got == {k: v for k, v in exp.items() if k not in ('gaps', 'lost')}
    assert inj.injected['crc'] + inj.injected['truncate'] + inj.injected['length'] == \
        600 - len(out)
    # adjacent faults (e.g. k = 35: garbage + crc) are expected, collisions resolved
    assert inj.injected['truncate'] == len([k for k in range(1, 600) if k % 11 == 0
                                            and k % 13 != 0])
    assert p.stats.bytes_fed == inj.bytes_sent


def test_injection_is_deterministic():
    rules = parse_faults('garbage:every=3,crc:every=4,truncate:every=5,length:every=7')
    a, _ = render_stream(rules, 100, seed=1)
    b, _ = render_stream(rules, 100, seed=1)
    c, _ = render_stream(rules, 100, seed=2)
    assert a == b and a != c


def test_pulse_source_quantises_and_cycles():
    batch = stub_batch()
    src = PulseSource.from_batch(batch, full_scale=2.5)
    assert src.adc_scale == 2.5 / 32768
    assert src.clipped.tolist() == [0, 0, 0, 2, 0, 0, 0]
    f = src.frame(10, 123, 456)  # pulse 10 mod 7 = 3
    assert (f.seq, f.stamp_ns, f.scan_id) == (123, 456, 1)
    assert f.flags & FLAG_CLIPPED
    assert f.samples[5] == 32767 and f.samples[6] == -32768
    np.testing.assert_allclose(f.voltage()[:5], batch.voltage[3, :5], atol=src.adc_scale / 2)
    np.testing.assert_array_equal(f.encoders, batch.encoders[3])
    assert src.truth[1]['hit'] is False and src.truth[1]['surface_point'] is None
    assert src.truth[0]['tof_us'] is None and src.truth[0]['label_name'] == 'aluminum'


def test_pty_port_reader_detection_and_link(tmp_path):
    link = str(tmp_path / 'dev')
    port = PtyPort(link)
    try:
        first = port.open()
        assert os.readlink(link) == first
        assert not port.reader_present()
        s = serial.Serial(link, 115200, timeout=0.1)
        try:
            assert port.reader_present()
            stop = threading.Event()
            assert port.write_all(b'hello', stop)
            assert s.read(5) == b'hello'
            assert port.drain(stop, timeout=1.0)
        finally:
            s.close()
        assert not port.reader_present()
        port.close()
        second = port.open()
        assert os.readlink(link) == second
    finally:
        port.close(unlink=True)
    assert not os.path.lexists(link)


def test_threaded_device_and_reader_in_process(tmp_path):
    """Unpaced device in a thread, reader on the same pty, faults on: counters match."""
    src = PulseSource.from_batch(stub_batch(m=256))
    rules = parse_faults('garbage:every=9,crc:every=10,truncate:every=15,length:every=21,'
                         'reopen:at=120:ms=50')
    inj = FaultInjector(rules, seed=3)
    truth = io.StringIO()
    out = io.StringIO()
    port = PtyPort(str(tmp_path / 'dev'))
    dev = VirtualDevice(src, port, rate=0, count=300, injector=inj, connect_grace=0.05,
                        truth_out=truth, out=out)
    t = threading.Thread(target=dev.run, daemon=True)
    t.start()
    reader = SerialReader(str(tmp_path / 'dev'), timeout=0.02, backoff_initial=0.01,
                          backoff_max=0.05)
    reader.start()
    try:
        t.join(20)
        assert not t.is_alive()
    finally:
        dev.stop.set()
        assert reader.stop(2.0)
        port.close(unlink=True)
    st = reader.stats()
    exp = dev.report()['expected']
    assert {k: getattr(st, k) for k in exp} == exp
    assert st.reconnects == 1
    assert len(out.getvalue().splitlines()) == 2  # two slave paths printed
    assert len(truth.getvalue().splitlines()) == 300
