"""messages.raw_cdr: the RawScan bytes the driver publishes decode to what make_raw builds
(every field exact), at every alignment of the frame_id and voltage lengths, and have the
length rclpy's serialiser gives (rclpy leaves padding bytes unset, so bytes are compared
through the decoder)."""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from dmdsm_common.messages import make_raw, raw_cdr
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
