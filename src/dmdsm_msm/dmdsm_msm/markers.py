"""/dmdsm/msm/boundaries: medium boundaries and the 95 % contour band as a MarkerArray.

* namespace ``boundary``: one LINE_STRIP per SVM hyperplane k.x = b, the outline of the
  plane's patch over the map's bounding box (grown by 5 mm), text ``c1 | c2``;
* namespace ``band``: one LINE_LIST with a segment x +- band * n across the contour at every
  contour point (the 95 % band along the GP normal).
The first marker is a DELETEALL so a new array replaces the previous one in a viewer.
"""

from __future__ import annotations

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


def boundary_markers(result: Any, contour: np.ndarray | None, frame_id: str, stamp: Any,
                     class_names: list[str]) -> MarkerArray:
    """MarkerArray of a MapResult (hyperplanes) and a contour (band, nx ny nz fields)."""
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
        x = np.stack([contour['x'], contour['y'], contour['z']], axis=-1).astype(np.float64)
        n = np.stack([contour['nx'], contour['ny'], contour['nz']], axis=-1).astype(np.float64)
        band = np.asarray(contour['band'], np.float64)[:, None]
        ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(n), axis=1) & \
            np.isfinite(band[:, 0])
        ends = np.empty((int(ok.sum()), 2, 3))  # segment i: ends[i, 0] -> ends[i, 1]
        ends[:, 0], ends[:, 1] = (x - band * n)[ok], (x + band * n)[ok]
        # one list of Python floats, one assignment (appending validates the list each time)
        m.points = [Point(x=px, y=py, z=pz) for px, py, pz in ends.reshape(-1, 3).tolist()]
        out.markers.append(m)
    return out
