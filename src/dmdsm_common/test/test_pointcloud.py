"""PointCloud2 <-> numpy: layouts, byte order, sub-arrays, and decoding by rosbags."""

from types import SimpleNamespace

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField

from dmdsm_common import pointcloud as pc

TYPES = [np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32, np.float32, np.float64]


def _twenty_field_dtype(order: str = '<') -> np.dtype:
    specs = []
    for i in range(20):
        typ = np.dtype(TYPES[i % len(TYPES)]).newbyteorder(order)
        count = 3 if i % 7 == 3 else 1
        specs.append((f'f{i}', typ, count))
    names, formats, offsets, off = [], [], [], 0
    for name, typ, count in specs:
        fmt = typ if count == 1 else np.dtype((typ, (count,)))
        names.append(name)
        formats.append(fmt)
        offsets.append(off)
        off += fmt.itemsize + 1  # one padding byte after every field
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                     'itemsize': off + 5})


def _random_points(dtype: np.dtype, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 256, size=n * dtype.itemsize, dtype=np.uint8)
    return raw.view(dtype).copy()


@pytest.mark.parametrize('order', ['<', '>'])
def test_round_trip_100k_points_20_fields_bit_exact(order):
    dtype = _twenty_field_dtype(order)
    pts = _random_points(dtype, 100_000)
    msg = pc.from_array(pts, 'base')
    assert msg.width == 100_000 and msg.height == 1
    assert msg.point_step == dtype.itemsize
    assert msg.row_step == dtype.itemsize * 100_000
    assert msg.is_bigendian == (order == '>')
    assert len(msg.fields) == 20
    back = pc.to_array(msg)
    # bit-exact: compare the raw bytes, NaN payloads included
    assert back.tobytes() == pts.tobytes()
    assert back.dtype == pts.dtype


def test_offsets_and_datatypes_match_hand_computation():
    dtype = pc.make_dtype([('x', np.float32), ('y', np.float32), ('z', np.float32),
                           ('modality', np.uint8), ('tof', np.float64), ('seq', np.uint32),
                           ('rgb', np.uint8, 3)], align=8)
    msg = pc.from_array(np.zeros(4, dtype), 'base')
    got = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    # x 0..4, y 4..8, z 8..12, modality 12, tof 13..21, seq 21..25, rgb 25..28, step 32
    assert got == [('x', 0, PointField.FLOAT32, 1), ('y', 4, PointField.FLOAT32, 1),
                   ('z', 8, PointField.FLOAT32, 1), ('modality', 12, PointField.UINT8, 1),
                   ('tof', 13, PointField.FLOAT64, 1), ('seq', 21, PointField.UINT32, 1),
                   ('rgb', 25, PointField.UINT8, 3)]
    assert msg.point_step == 32
    assert msg.row_step == 128


def test_decodes_a_hand_built_message_with_row_padding():
    msg = PointCloud2()
    msg.height, msg.width = 2, 2
    msg.fields = [PointField(name='x', offset=0, datatype=PointField.FLOAT32, count=1),
                  PointField(name='i', offset=4, datatype=PointField.UINT16, count=1)]
    msg.point_step = 8
    msg.row_step = 20  # 4 bytes of padding at the end of each row
    rows = []
    for r in range(2):
        row = np.zeros(2, np.dtype({'names': ['x', 'i'], 'formats': ['<f4', '<u2'],
                                    'offsets': [0, 4], 'itemsize': 8}))
        row['x'] = [r + 0.5, r + 1.5]
        row['i'] = [10 * r, 10 * r + 1]
        rows.append(row.tobytes() + b'\xff' * 4)
    msg.data = b''.join(rows)
    out = pc.to_array(msg, keep_organized=True)
    assert out.shape == (2, 2)
    np.testing.assert_array_equal(out['x'], [[0.5, 1.5], [1.5, 2.5]])
    np.testing.assert_array_equal(out['i'], [[0, 1], [10, 11]])


def test_is_dense_reflects_nan():
    dtype = pc.make_dtype([('x', np.float32), ('y', np.float32), ('z', np.float32)])
    pts = np.zeros(3, dtype)
    assert pc.from_array(pts).is_dense
    pts['y'][1] = np.nan
    assert not pc.from_array(pts).is_dense


def test_bad_layouts_are_rejected():
    with pytest.raises(pc.PointCloudError, match='beyond point_step'):
        pc.fields_to_dtype([PointField(name='x', offset=2, datatype=7, count=1)], 4)
    with pytest.raises(pc.PointCloudError, match='overlap'):
        pc.fields_to_dtype([PointField(name='a', offset=0, datatype=7, count=1),
                            PointField(name='b', offset=2, datatype=7, count=1)], 8)
    with pytest.raises(pc.PointCloudError, match='unknown PointField datatype'):
        pc.fields_to_dtype([PointField(name='a', offset=0, datatype=9, count=1)], 8)
    msg = pc.from_array(np.zeros(10, pc.make_dtype([('x', np.float32)])))
    msg.data = msg.data[:-1]
    with pytest.raises(pc.PointCloudError, match='data holds'):
        pc.to_array(msg)


@pytest.mark.parametrize('case', ['huge_count', 'zero_point_step', 'negative_offset',
                                  'negative_row_step'])
def test_layouts_numpy_cannot_read_raise_point_cloud_error(case):
    """A node catches PointCloudError on every cloud it decodes: a layout numpy itself
    refuses (a count beyond a C int, an itemsize of 0, ...) must not escape as another type."""
    good = pc.from_array(np.zeros(4, pc.make_dtype([('x', np.float32)])))
    msg = SimpleNamespace(height=good.height, width=good.width, point_step=good.point_step,
                          row_step=good.row_step, is_bigendian=False, data=bytes(good.data),
                          fields=[SimpleNamespace(name='x', offset=0, datatype=7, count=1)])
    if case == 'huge_count':
        msg.fields[0].count = 2**31 - 1
    elif case == 'zero_point_step':
        msg.fields, msg.point_step, msg.row_step = [], 0, 0
    elif case == 'negative_offset':
        msg.fields[0].offset = -4
    else:
        msg.row_step, msg.height = -16, 2
    with pytest.raises(pc.PointCloudError):
        pc.to_array(msg)


def test_covariance_pack_unpack():
    dtype = pc.make_dtype([(n, np.float64) for n in ('x', 'y', 'z', *pc.COV_FIELDS)])
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5, 3, 3))
    cov = a @ a.transpose(0, 2, 1)
    pts = np.zeros(5, dtype)
    pc.pack_covariance(pts, cov)
    np.testing.assert_array_equal(pc.unpack_covariance(pts), cov)


def test_cloud_is_decoded_by_rosbags():
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    dtype = pc.make_dtype([('x', np.float32), ('y', np.float32), ('z', np.float32),
                           ('label', np.uint32), ('prob', np.float32, 2), ('tof', np.float64)])
    pts = _random_points(dtype, 1000, seed=3)
    msg = pc.from_array(pts, 'base')
    store = get_typestore(Stores.ROS2_KILTED)
    decoded = store.deserialize_cdr(serialize_message(msg), 'sensor_msgs/msg/PointCloud2')
    assert decoded.header.frame_id == 'base'
    assert decoded.width == 1000
    assert [f.name for f in decoded.fields] == list(dtype.names)
    back = pc.to_array(decoded)  # rosbags message objects decode through the same module
    assert back.tobytes() == pts.tobytes()


def test_layout_cache_keys_on_every_attribute():
    """The cached dtypes differ whenever any PointField attribute, the step or the order does."""
    def f(name, offset, datatype=PointField.FLOAT32, count=1):
        return PointField(name=name, offset=offset, datatype=datatype, count=count)

    base = pc.fields_to_dtype([f('x', 0), f('y', 4)], 8)
    assert pc.fields_to_dtype([f('x', 0), f('y', 4)], 8) == base
    variants = [pc.fields_to_dtype([f('x', 4), f('y', 0)], 8),
                pc.fields_to_dtype([f('x', 0), f('z', 4)], 8),
                pc.fields_to_dtype([f('x', 0), f('y', 4, PointField.INT32)], 8),
                pc.fields_to_dtype([f('x', 0), f('y', 4)], 12),
                pc.fields_to_dtype([f('x', 0), f('y', 4)], 8, is_bigendian=True),
                pc.fields_to_dtype([f('x', 0, count=2)], 8)]
    assert all(v != base for v in variants)
    # dtype -> fields: fresh PointField objects every call (no shared mutable state)
    a, b = pc.dtype_to_fields(base), pc.dtype_to_fields(base)
    assert [(x.name, x.offset) for x in a] == [('x', 0), ('y', 4)]
    assert a[0] is not b[0]


def _msg_fields(m) -> tuple:
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, m.height, m.width,
            [(f.name, f.offset, f.datatype, f.count) for f in m.fields], m.is_bigendian,
            m.point_step, m.row_step, bytes(m.data), m.is_dense)


@pytest.mark.parametrize('frame_id', ['', 'b', 'ab', 'abc', 'base', 'base_link', 'abcde'])
@pytest.mark.parametrize('n', [0, 1, 7])
def test_to_cdr_is_what_rclpy_serialises(frame_id, n):
    """to_cdr has serialize_message's layout (every frame_id length mod 4, odd field names,
    sub-arrays, 1-byte fields): both decoders read it back as the same message, and the bytes
    agree outside the padding (rclpy leaves padding bytes uninitialised)."""
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_KILTED)
    for dtype in (_twenty_field_dtype('<'), _twenty_field_dtype('>'),
                  pc.make_dtype([('x', np.float32), ('lbl', np.uint8)])):
        pts = _random_points(dtype, n, seed=n)
        stamp = Time(sec=1_700_000_000, nanosec=123_456_789)
        ours = pc.to_cdr(pts, frame_id, stamp)
        theirs = serialize_message(pc.from_array(pts, frame_id, stamp))
        assert len(ours) == len(theirs)
        ref = pc.from_array(pts, frame_id, stamp)
        assert _msg_fields(deserialize_message(ours, PointCloud2)) == _msg_fields(ref)
        back = store.deserialize_cdr(ours, 'sensor_msgs/msg/PointCloud2')
        assert back.header.frame_id == frame_id
        got = pc.to_array(back)  # a copy: numpy copies field by field, not the padding
        assert all(got[f].tobytes() == pts[f].tobytes() for f in dtype.names)
        # padding positions: where two serialisations of the same message disagree is where
        # rclpy wrote nothing; everything else must be byte-equal
        diff = np.frombuffer(ours, np.uint8) != np.frombuffer(theirs, np.uint8)
        assert np.all(np.frombuffer(ours, np.uint8)[diff] == 0)


def test_to_cdr_defaults_and_is_dense():
    from rclpy.serialization import deserialize_message

    pts = np.zeros(3, pc.make_dtype([('x', np.float32)]))
    m = deserialize_message(pc.to_cdr(pts), PointCloud2)
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (0, 0, '')
    assert m.is_dense
    pts['x'][1] = np.nan
    assert not deserialize_message(pc.to_cdr(pts), PointCloud2).is_dense
    assert deserialize_message(pc.to_cdr(pts, is_dense=True), PointCloud2).is_dense
    with pytest.raises(pc.PointCloudError):
        pc.to_cdr(np.zeros((2, 2, 2), pts.dtype))


def _mixed_float_dtype(order: str) -> np.dtype:
    """u1, a float32 triple, an int32 and a float64, unaligned, with a trailing pad."""
    return np.dtype({'names': ['a', 'v', 'k', 'd'],
                     'formats': [np.dtype('u1'), np.dtype((np.dtype(order + 'f4'), (3,))),
                                 np.dtype(order + 'i4'), np.dtype(order + 'f8')],
                     'offsets': [0, 1, 13, 17], 'itemsize': 28})


@pytest.mark.parametrize('order', ['<', '>'])
def test_is_dense_checks_every_float_element(order):
    dtype = _mixed_float_dtype(order)
    pts = np.zeros(4, dtype)
    pts['k'] = -1  # all-ones bytes in an int field are not a float NaN
    assert pc.from_array(pts).is_dense
    for field, index in (('v', (2, 2)), ('d', 3)):
        bad = pts.copy()
        bad[field][index] = np.nan
        assert not pc.from_array(bad).is_dense


def test_concat_rows_equals_numpy_concatenate():
    dtype = _twenty_field_dtype('<')
    parts = [_random_points(dtype, n, seed=n) for n in (3, 0, 1, 5)]
    got = pc.concat_rows(parts, dtype)
    ref = np.concatenate(parts)
    assert got.dtype == dtype and got.flags.writeable
    assert all(got[f].tobytes() == ref[f].tobytes() for f in dtype.names)
    # a strided part, and no parts at all
    got = pc.concat_rows([parts[3][::2], parts[0]], dtype)
    assert all(got[f].tobytes() == np.concatenate([parts[3][::2], parts[0]])[f].tobytes()
               for f in dtype.names)
    assert pc.concat_rows([], dtype).dtype == dtype and pc.concat_rows([], dtype).size == 0
    # another dtype among the parts: numpy's own promotion (or its error)
    other = pc.make_dtype([('f0', np.int8)])
    with pytest.raises(TypeError):
        pc.concat_rows([parts[0], np.zeros(1, other)], dtype)


@pytest.mark.parametrize('order', ['<', '>'])
def test_dense_flags_equal_each_clouds_own_is_dense(order):
    dtype = _mixed_float_dtype(order)
    rng = np.random.default_rng(3)
    parts = []
    for n in rng.integers(0, 4, 60):
        p = np.zeros(n, dtype)
        p['k'] = -1
        if n and rng.random() < 0.4:  # one non-finite value somewhere in some clouds
            field = ('v', 'd')[int(rng.integers(2))]
            i = int(rng.integers(n))
            if field == 'v':
                p['v'][i, int(rng.integers(3))] = (np.nan, np.inf)[int(rng.integers(2))]
            else:
                p['d'][i] = -np.inf
        parts.append(p)
    got = pc.dense_flags(parts, dtype)
    assert got == [pc.from_array(p).is_dense for p in parts]
    assert False in got and True in got  # both cases occur
    assert pc.dense_flags([], dtype) == []


@pytest.mark.parametrize('order', ['<', '>'])
@pytest.mark.parametrize('frame_id', ['', 'b', 'base_link_odd'])
def test_from_cdr_decodes_what_rclpy_and_to_cdr_write(order, frame_id):
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message

    pts = _random_points(_twenty_field_dtype(order), 9, seed=4)
    stamp = Time(sec=-3, nanosec=123456789)
    msg = pc.from_array(pts, frame_id, stamp)
    for data in (serialize_message(msg), pc.to_cdr(pts, frame_id, stamp)):
        view = pc.from_cdr(data)
        assert (view.header.frame_id, view.header.stamp) == (frame_id, stamp)
        assert (view.height, view.width, view.point_step, view.row_step) == \
            (msg.height, msg.width, msg.point_step, msg.row_step)
        assert view.is_bigendian == msg.is_bigendian and view.is_dense == msg.is_dense
        assert [tuple(f) for f in view.fields] == \
            [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
        out = pc.to_array(view)
        assert out.dtype == pts.dtype and out.tobytes() == pts.tobytes()  # padding too


def test_from_cdr_organised_cloud_with_row_padding():
    from rclpy.serialization import serialize_message

    msg = PointCloud2()
    msg.height, msg.width = 2, 2
    msg.fields = [PointField(name='x', offset=0, datatype=PointField.FLOAT32, count=1),
                  PointField(name='i', offset=4, datatype=PointField.UINT16, count=1)]
    msg.point_step, msg.row_step = 8, 20
    msg.data = bytes(range(40))
    got = pc.to_array(pc.from_cdr(serialize_message(msg)), keep_organized=True)
    assert got.tobytes() == pc.to_array(msg, keep_organized=True).tobytes()


def test_from_cdr_refuses_malformed_bytes():
    from rclpy.serialization import serialize_message

    data = serialize_message(pc.from_array(_random_points(_twenty_field_dtype(), 3), 'base'))
    for cut in (0, 3, 7, 20, len(data) // 2, len(data) - 1):
        with pytest.raises(pc.PointCloudError):
            pc.from_cdr(data[:cut])
    with pytest.raises(pc.PointCloudError, match='little-endian'):
        pc.from_cdr(b'\0\0' + data[2:])  # big-endian CDR
    huge = bytearray(data)
    # encapsulation 4, stamp 8, frame_id 4 + 'base' NUL 5 + pad 3, height 4, width 4: count
    huge[32:36] = (10**9).to_bytes(4, 'little')
    with pytest.raises(pc.PointCloudError):
        pc.from_cdr(bytes(huge))


def test_from_cdr_known_layouts_are_not_confused():
    """from_cdr remembers the field blocks it decoded: clouds of two layouts with the same
    number of fields (other names, other types), decoded alternately, each keep their own
    fields and values, and every truncation of a known layout's bytes is still refused."""
    a_t = pc.make_dtype([('x', '<f4'), ('y', '<f4'), ('seq', '<u4')])
    b_t = pc.make_dtype([('x', '<f4'), ('z', '<f8'), ('seq', '<u2')])
    a = _random_points(a_t, 4, seed=1)
    b = _random_points(b_t, 5, seed=2)
    for _ in range(3):
        for pts in (a, b):
            view = pc.from_cdr(pc.to_cdr(pts, 'base'))
            assert [f.name for f in view.fields] == list(pts.dtype.names)
            out = pc.to_array(view)
            assert out.dtype == pts.dtype and out.tobytes() == pts.tobytes()
    data = pc.to_cdr(a, 'base')
    pc.from_cdr(data)  # known now
    for cut in range(len(data)):
        with pytest.raises(pc.PointCloudError):
            pc.from_cdr(data[:cut])
    assert pc.from_cdr(bytearray(data)).width == 4  # not only bytes
