"""/dmdsm/msm/boundaries: medium boundaries and the 95 % contour band as a MarkerArray.

* namespace ``boundary``: one LINE_STRIP per SVM hyperplane k.x = b, the outline of the
  plane's patch over the map's bounding box (grown by 5 mm), text ``c1 | c2``;
* namespace ``band``: one LINE_LIST with a segment x +- band * n across the contour at every
  contour point (the 95 % band along the GP normal).
The first marker is a DELETEALL so a new array replaces the previous one in a viewer.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray


def _plane_patch(k: np.ndarray, b: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Corners (5, 3) of the plane k.x = b over the box [lo, hi] (a closed outline)."""
    centre = 0.5 * (lo + hi)
    origin = centre - (centre @ k - b) * k
    helper = np.eye(3)[int(np.argmin(np.abs(k)))]
    u = np.cross(k, helper)
    u /= np.linalg.norm(u)
    w = np.cross(k, u)
    half = 0.5 * float(np.linalg.norm(hi - lo))
    corners = [origin + half * (su * u + sw * w)
               for su, sw in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))]
    return np.array(corners)


def _band_ends(contour: np.ndarray) -> np.ndarray:
    """Band segment ends (2 N, 3) [m]: x - band * n, x + band * n per finite contour point."""
    x = np.stack([contour['x'], contour['y'], contour['z']], axis=-1).astype(np.float64)
    n = np.stack([contour['nx'], contour['ny'], contour['nz']], axis=-1).astype(np.float64)
    band = np.asarray(contour['band'], np.float64)[:, None]
    ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(n), axis=1) & \
        np.isfinite(band[:, 0])
    ends = np.empty((int(ok.sum()), 2, 3))  # segment i: ends[i, 0] -> ends[i, 1]
    x, n, band = x[ok], n[ok], band[ok]  # the others never enter the products (no NaN warning)
    ends[:, 0], ends[:, 1] = x - band * n, x + band * n
    return ends.reshape(-1, 3)


def boundary_markers(result: Any, contour: np.ndarray | None, frame_id: str, stamp: Any,
                     class_names: list[str], band_points: bool = True) -> MarkerArray:
    """MarkerArray of a MapResult (hyperplanes) and a contour (band, nx ny nz fields).
    ``band_points=False`` leaves the band marker's points empty (see :func:`boundary_cdr`)."""
    out = MarkerArray()
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame_id
    out.markers.append(clear)
    rows = result.rows
    if rows.size:
        pts = np.stack([rows['x'], rows['y'], rows['z']], axis=-1).astype(np.float64)
        lo, hi = pts.min(axis=0) - 0.005, pts.max(axis=0) + 0.005
    else:
        lo, hi = -np.full(3, 0.01), np.full(3, 0.01)
    for i, plane in enumerate(result.hyperplanes):
        m = Marker(ns='boundary', id=i, type=Marker.LINE_STRIP, action=Marker.ADD)
        m.header.frame_id = frame_id
        if stamp is not None:
            m.header.stamp = stamp
        m.scale.x = 0.0005
        m.color.r, m.color.g, m.color.b, m.color.a = 0.0, 0.0, 0.0, 1.0
        m.pose.orientation.w = 1.0
        for c in _plane_patch(np.asarray(plane.k, float), float(plane.b), lo, hi):
            m.points.append(Point(x=float(c[0]), y=float(c[1]), z=float(c[2])))
        names = [class_names[c] if 0 <= c < len(class_names) else str(c)
                 for c in (plane.c1, plane.c2)]
        m.text = f'{names[0]} | {names[1]}'
        out.markers.append(m)
    if contour is not None and contour.size and 'band' in (contour.dtype.names or ()):
        m = Marker(ns='band', id=0, type=Marker.LINE_LIST, action=Marker.ADD)
        m.header.frame_id = frame_id
        if stamp is not None:
            m.header.stamp = stamp
        m.scale.x = 0.0002
        m.color.r, m.color.g, m.color.b, m.color.a = 1.0, 0.6, 0.0, 0.6
        m.pose.orientation.w = 1.0
        if band_points:
            # one list of Python floats, one assignment (appending validates the list)
            m.points = [Point(x=px, y=py, z=pz) for px, py, pz in _band_ends(contour).tolist()]
        out.markers.append(m)
    return out


def boundary_cdr(result: Any, contour: np.ndarray | None, frame_id: str, stamp: Any,
                 class_names: list[str]) -> bytes:
    """What ``serialize_message(boundary_markers(...))`` gives, without building a
    ``geometry_msgs/Point`` per band end (138 000 of them took 0.8 s for a 10 000-pulse
    contour): the band's points go from numpy straight into the CDR."""
    msg = boundary_markers(result, contour, frame_id, stamp, class_names, band_points=False)
    w = _Cdr()
    w.u32(len(msg.markers))
    for m in msg.markers:
        band = m.ns == 'band' and contour is not None
        _marker(w, m, _band_ends(contour) if band else None)
    return w.bytes()


class _Cdr:
    """Little-endian CDR (XCDR1, as Fast-CDR writes for ROS 2): alignment to the size of each
    primitive, counted from the end of the 4-byte encapsulation header."""

    def __init__(self) -> None:
        self._parts: list[bytes] = [b'\0\1\0\0']
        self._n = 0  # body bytes so far

    def _put(self, data: bytes, align: int) -> None:
        pad = -self._n % align
        if pad:
            self._parts.append(b'\0' * pad)
        self._parts.append(data)
        self._n += pad + len(data)

    def u32(self, v: int) -> None:
        self._put(struct.pack('<I', v), 4)

    def i32(self, v: int) -> None:
        self._put(struct.pack('<i', v), 4)

    def boolean(self, v: bool) -> None:
        self._put(struct.pack('<?', v), 1)

    def f64s(self, *v: float) -> None:
        self._put(struct.pack(f'<{len(v)}d', *v), 8)

    def f32s(self, *v: float) -> None:
        self._put(struct.pack(f'<{len(v)}f', *v), 4)

    def string(self, text: str) -> None:
        raw = text.encode('utf-8') + b'\0'
        self.u32(len(raw))
        self._put(raw, 1)

    def octets(self, data: Any) -> None:
        raw = bytes(data)
        self.u32(len(raw))
        if raw:
            self._put(raw, 1)

    def array(self, a: np.ndarray, align: int) -> None:
        """A sequence's elements (the count written before), from a little-endian array."""
        if a.size:
            self._put(np.ascontiguousarray(a).tobytes(), align)

    def header(self, h: Any) -> None:
        self.i32(h.stamp.sec)
        self.u32(h.stamp.nanosec)
        self.string(h.frame_id)

    def bytes(self) -> bytes:
        return b''.join(self._parts)


def _marker(w: _Cdr, m: Marker, points: np.ndarray | None) -> None:
    """One visualization_msgs/Marker; ``points`` (N, 3) [m] replaces ``m.points``."""
    w.header(m.header)
    w.string(m.ns)
    w.i32(m.id)
    w.i32(m.type)
    w.i32(m.action)
    p, q = m.pose.position, m.pose.orientation
    w.f64s(p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    w.f64s(m.scale.x, m.scale.y, m.scale.z)
    w.f32s(m.color.r, m.color.g, m.color.b, m.color.a)
    w.i32(m.lifetime.sec)
    w.u32(m.lifetime.nanosec)
    w.boolean(m.frame_locked)
    if points is None:
        points = np.array([[c.x, c.y, c.z] for c in m.points], np.float64).reshape(-1, 3)
    w.u32(len(points))
    w.array(points.astype('<f8', copy=False), 8)
    w.u32(len(m.colors))
    w.array(np.array([[c.r, c.g, c.b, c.a] for c in m.colors], '<f4'), 4)
    w.string(m.texture_resource)
    w.header(m.texture.header)
    w.string(m.texture.format)
    w.octets(m.texture.data)
    w.u32(len(m.uv_coordinates))
    w.array(np.array([[c.u, c.v] for c in m.uv_coordinates], '<f4'), 4)
    w.string(m.text)
    w.string(m.mesh_resource)
    w.string(m.mesh_file.filename)
    w.octets(m.mesh_file.data)
    w.boolean(m.mesh_use_embedded_materials)
