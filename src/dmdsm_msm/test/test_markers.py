"""/dmdsm/msm/boundaries markers: a DELETEALL, one outline per hyperplane, the contour band."""

from types import SimpleNamespace

import numpy as np
from visualization_msgs.msg import Marker

from dmdsm_fusion.stage import CONTOUR_DTYPE
from dmdsm_msm.markers import boundary_markers
from dmdsm_msm.mbs import Hyperplane


def _contour(n: int) -> np.ndarray:
    rows = np.zeros(n, CONTOUR_DTYPE)
    rows['x'] = np.linspace(0.0, 0.01, n)
    rows['nz'] = 1.0
    rows['band'] = np.linspace(1e-4, 2e-4, n)
    return rows


def test_band_segments_and_plane_outline():
    contour = _contour(5)
    contour['band'][2] = np.nan  # no band there: no segment
    plane = Hyperplane(k=np.array([0.0, 0.0, 1.0]), b=0.002, c1=1, c2=0)
    result = SimpleNamespace(rows=contour[['x', 'y', 'z']], hyperplanes=[plane])
    out = boundary_markers(result, contour, 'base', None, ['air', 'water'])
    clear, outline, band = out.markers
    assert clear.action == Marker.DELETEALL
    assert outline.type == Marker.LINE_STRIP and outline.text == 'water | air'
    corners = np.array([[p.x, p.y, p.z] for p in outline.points])
    assert corners.shape == (5, 3) and np.allclose(corners[:, 2], 0.002)
    assert np.allclose(corners[0], corners[-1])  # closed
    assert band.type == Marker.LINE_LIST and band.ns == 'band'
    ends = np.array([[p.x, p.y, p.z] for p in band.points]).reshape(-1, 2, 3)
    keep = [0, 1, 3, 4]
    assert ends.shape == (4, 2, 3)
    x = np.stack([contour['x'], contour['y'], contour['z']], axis=-1)[keep].astype(float)
    b = contour['band'][keep].astype(float)[:, None]
    np.testing.assert_allclose(ends[:, 0], x - b * [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(ends[:, 1], x + b * [0, 0, 1], atol=1e-12)


def test_no_contour_no_band():
    result = SimpleNamespace(rows=np.zeros(0, CONTOUR_DTYPE), hyperplanes=[])
    out = boundary_markers(result, None, 'base', None, [])
    assert [m.action for m in out.markers] == [Marker.DELETEALL]


def test_boundary_cdr_is_what_rclpy_serialises():
    """Same bytes as serialize_message of the message (rclpy leaves alignment padding
    uninitialised, so equality is checked field by field after decoding, and on length),
    for an empty map, a map with planes and a band, and odd string lengths (alignment)."""
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    from dmdsm_msm.markers import boundary_cdr

    contour = _contour(7)
    contour['band'][3] = np.inf
    planes = [Hyperplane(k=np.array([0.0, 0.6, 0.8]), b=0.001, c1=0, c2=2),
              Hyperplane(k=np.array([1.0, 0.0, 0.0]), b=-0.002, c1=2, c2=1)]
    cases = [
        (SimpleNamespace(rows=contour[['x', 'y', 'z']][:0], hyperplanes=[]), None, 'b'),
        (SimpleNamespace(rows=contour[['x', 'y', 'z']], hyperplanes=planes), contour, 'base'),
        (SimpleNamespace(rows=contour[['x', 'y', 'z']], hyperplanes=planes[:1]), contour,
         'frame_of_odd_len'),
    ]
    for result, cont, frame in cases:
        stamp = Time(sec=17, nanosec=999)
        msg = boundary_markers(result, cont, frame, stamp, ['air', 'water', 'pet'])
        ours = boundary_cdr(result, cont, frame, stamp, ['air', 'water', 'pet'])
        ref = serialize_message(msg)
        assert len(ours) == len(ref)
        # decoded against decoded: float32 fields (colours) hold the rounded values on both
        assert deserialize_message(ours, MarkerArray) == deserialize_message(ref, MarkerArray)
        assert len(deserialize_message(ours, MarkerArray).markers) == len(msg.markers)
        assert ours[:4] == ref[:4]
