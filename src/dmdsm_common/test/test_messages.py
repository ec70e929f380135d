"""messages.raw_cdr: the RawScan bytes the driver publishes decode to what make_raw builds
(every field exact), at every alignment of the frame_id and voltage lengths, and have the
length rclpy's serialiser gives (rclpy leaves padding bytes unset, so bytes are compared
through the decoder). messages.raw_from_cdr reads rclpy's, raw_cdr's and big-endian bytes to
the same fields and rejects truncated or foreign bytes with the reason."""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from dmdsm_common.messages import (
    make_raw,
    raw_cdr,
    raw_from_cdr,
    raw_to_arrays,
    read_raws,
    voltage_array,
)
from dmdsm_msgs.msg import RawScan


def _args(rng, frame_id, m):
    return (frame_id, int(rng.integers(0, 2**31 * 10**9)),
            int(rng.integers(0, 2**64, dtype=np.uint64)), int(rng.integers(0, 2**32)),
            float(rng.normal()) * 1e7, rng.normal(size=m).astype(np.float32),
            rng.normal(size=3), rng.normal(size=(3, 3)), rng.normal(size=3),
            rng.normal(size=(3, 3)))


@pytest.mark.parametrize('frame_id', ['', 'b', 'ba', 'bas', 'base', 'base_', 'base_li',
                                      'base_lin', 'bâse'])
@pytest.mark.parametrize('m', [0, 1, 3, 4096, 4097])
def test_raw_cdr_decodes_to_make_raw(frame_id, m):
    rng = np.random.default_rng(len(frame_id) * 10_000 + m)
    args = _args(rng, frame_id, m)
    ref = make_raw(*args)
    data = raw_cdr(*args)
    assert len(data) == len(serialize_message(ref))
    got = deserialize_message(data, RawScan)
    assert got.header == ref.header and got.seq == ref.seq and got.scan_id == ref.scan_id
    assert got.sample_rate == ref.sample_rate
    np.testing.assert_array_equal(np.frombuffer(got.voltage, np.float32),
                                  np.frombuffer(ref.voltage, np.float32))
    assert got.position == ref.position and got.direction == ref.direction
    np.testing.assert_array_equal(got.position_covariance, ref.position_covariance)
    np.testing.assert_array_equal(got.direction_covariance, ref.direction_covariance)


def _assert_view_equals(view, ref):
    """Every field of a RawScanView equal to the rclpy message's."""
    assert view.header.frame_id == ref.header.frame_id
    assert (view.header.stamp.sec, view.header.stamp.nanosec) == (ref.header.stamp.sec,
                                                                   ref.header.stamp.nanosec)
    assert (view.seq, view.scan_id, view.sample_rate) == (ref.seq, ref.scan_id, ref.sample_rate)
    np.testing.assert_array_equal(view.voltage, np.frombuffer(ref.voltage, np.float32))
    assert tuple(view.position) == (ref.position.x, ref.position.y, ref.position.z)
    assert tuple(view.direction) == (ref.direction.x, ref.direction.y, ref.direction.z)
    np.testing.assert_array_equal(view.position_covariance, ref.position_covariance)
    np.testing.assert_array_equal(view.direction_covariance, ref.direction_covariance)


@pytest.mark.parametrize('frame_id', ['', 'b', 'bas', 'base', 'base_li', 'base_lin', 'bâse'])
@pytest.mark.parametrize('m', [0, 1, 3, 4096, 4097])
def test_raw_from_cdr_reads_what_rclpy_and_raw_cdr_write(frame_id, m):
    rng = np.random.default_rng(len(frame_id) * 10_000 + m + 1)
    args = _args(rng, frame_id, m)
    ref = make_raw(*args)
    for data in (serialize_message(ref), raw_cdr(*args)):
        view = raw_from_cdr(data)
        _assert_view_equals(view, ref)
        assert view.data is data
    # and what stacks them: raw_to_arrays gives the same arrays for views and messages
    a, b = raw_to_arrays([raw_from_cdr(raw_cdr(*args))] * 3), raw_to_arrays([ref] * 3)
    for name in ('stamp_ns', 'seq', 'scan_id', 'sample_rate', 'voltage', 'position',
                 'position_cov', 'direction', 'direction_cov'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.frame_id == b.frame_id


def test_raw_from_cdr_reads_big_endian():
    """Plain CDR in big-endian byte order (encapsulation 0000), written here by rosbags."""
    from dmdsm_driver.bag import typestore

    rng = np.random.default_rng(3)
    ref = make_raw(*_args(rng, 'base_link', 100))
    store = typestore()
    mod = store.types['dmdsm_msgs/msg/RawScan']
    ros = store.deserialize_cdr(serialize_message(ref), 'dmdsm_msgs/msg/RawScan')
    assert isinstance(ros, mod)
    data = bytes(store.serialize_cdr(ros, 'dmdsm_msgs/msg/RawScan', little_endian=False))
    assert data[:2] == b'\0\0'
    view = raw_from_cdr(data)
    _assert_view_equals(view, ref)
    assert voltage_array(view.voltage).dtype == np.float32


def test_raw_from_cdr_rejects_what_is_not_a_rawscan():
    rng = np.random.default_rng(4)
    good = raw_cdr(*_args(rng, 'base', 16))
    raw_from_cdr(good)
    for cut in range(len(good)):  # every truncation, with the reason
        with pytest.raises(ValueError, match='RawScan CDR'):
            raw_from_cdr(good[:cut])
    with pytest.raises(ValueError, match='encapsulation 0007'):
        raw_from_cdr(b'\0\7' + good[2:])  # XCDR2
    bad_utf8 = bytearray(good)
    bad_utf8[16] = 0xFF                     # first byte of frame_id 'base'
    with pytest.raises(ValueError, match='not UTF-8'):
        raw_from_cdr(bytes(bad_utf8))
    no_nul = bytearray(good)
    no_nul[16 + 4] = ord('x')               # the NUL after 'base'
    with pytest.raises(ValueError, match='NUL'):
        raw_from_cdr(bytes(no_nul))
    huge = bytearray(good)
    huge[12:16] = (2**31).to_bytes(4, 'little')  # frame_id length past the end
    with pytest.raises(ValueError, match='does not fit'):
        raw_from_cdr(bytes(huge))


def test_read_raws_keeps_order_and_hands_the_rest_to_reject():
    rng = np.random.default_rng(5)
    good = [raw_cdr(*_args(rng, 'base', 8)) for _ in range(3)]
    reasons = []
    got = read_raws([good[0], good[1][:30], good[1], b'\0\7' + good[2][2:], good[2]],
                    reasons.append)
    assert [v.data for v in got] == good
    assert len(reasons) == 2 and all(r.startswith('RawScan CDR') for r in reasons)
