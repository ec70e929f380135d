"""Scene objects and vectorised ray casting / surface distance (no rclpy).

All coordinates are in the turntable frame {B} (metres).  Three shapes:

* ``Cylinder``: base centre ``center``, unit ``axis``, ``radius``, ``height``.  Either solid
  (``material``) or a hollow shell (``wall`` material + thickness) holding an optional ``fill``
  up to ``fill_level`` (measured along the axis from the base); above the level the wall is
  backed by air.  Caps are closed.
* ``Box``: ``center``, ``size`` (x, y, z edge lengths in the box frame), ``rotation``
  (3x3, box frame -> {B}).  Solid, or hollow with wall/fill like the cylinder (level measured
  from the box bottom along the box z axis).
* ``Extrusion``: a polyline ``profile`` [[x, z], ...] (x non-decreasing) in the object's x-z
  plane, extruded along y over ``length`` (centred on y = 0), translated by ``center`` and
  rotated by ``rotation``.  Its top surface is the polyline ridge (a slot is a step profile);
  the solid lies below the profile down to ``min(z) - depth``.  Always solid.

The outer surface is "the true surface" for contour errors; for hollow objects the wall's
inner face only matters for the layer stack (wall material, thickness, backing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['Cylinder', 'Box', 'Extrusion', 'SceneObject', 'RayHits', 'cast_rays',
           'distance_to_surface', 'rotation_from_deg']

_EPS = 1e-12


def rotation_from_deg(rpy_deg) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) from [roll, pitch, yaw] in degrees."""
    rx, ry, rz = np.deg2rad(np.asarray(rpy_deg, dtype=float))
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    r_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    r_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    r_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return r_z @ r_y @ r_x


@dataclass
class _Base:
    name: str
    material: str | None = None      # solid material (None for a hollow shell)
    wall: str | None = None          # wall material of a hollow shell
    wall_thickness: float = 0.0      # m
    fill: str | None = None          # fill material (None: empty)
    fill_level: float = 0.0          # m above the base / bottom
    variability: float = 1.0         # multiplies the sensor's per-pulse jitters on this object

    @property
    def hollow(self) -> bool:
        return self.wall is not None

    @property
    def surface_material(self) -> str:
        """Material the beam meets first."""
        return self.wall if self.hollow else self.material  # type: ignore[return-value]

    def class_label(self, filled: bool) -> str:
        """Class name: the material, or ``wall|backing`` for a hollow shell."""
        if not self.hollow:
            return str(self.material)
        return f'{self.wall}|{self.fill if (filled and self.fill) else "air"}'

    def class_labels(self) -> list[str]:
        """Every class this object can produce, fill first (documented order)."""
        if not self.hollow:
            return [str(self.material)]
        out = []
        if self.fill and self.fill_level > 0:
            out.append(self.class_label(True))
        if not (self.fill and self.fill_level >= self._full_level()):
            out.append(self.class_label(False))
        return out

    def _full_level(self) -> float:
        return np.inf


@dataclass
class Cylinder(_Base):
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    radius: float = 0.01
    height: float = 0.01

    def _full_level(self) -> float:
        return self.height


@dataclass
class Box(_Base):
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    size: np.ndarray = field(default_factory=lambda: np.full(3, 0.01))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def _full_level(self) -> float:
        return float(self.size[2])


@dataclass
class Extrusion(_Base):
    profile: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))  # (K, 2) x, z
    length: float = 0.01
    depth: float = 0.01
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def polygon(self) -> np.ndarray:
        """Closed cross-section polygon (x, z), clockwise: ridge, right side, bottom, left."""
        p = np.asarray(self.profile, dtype=float)
        zb = p[:, 1].min() - self.depth
        return np.vstack([p, [[p[-1, 0], zb], [p[0, 0], zb]]])


SceneObject = Cylinder | Box | Extrusion


@dataclass
class RayHits:
    """Per-ray result of ``cast_rays`` (n rays).

    Attributes:
        hit: (n,) bool.
        distance: (n,) m along the (unit) ray, inf where no hit.
        point: (n, 3) surface point in {B}, NaN where no hit.
        normal: (n, 3) outward unit normal at the hit, NaN where no hit.
        obj: (n,) int object index, -1 where no hit.
        filled: (n,) bool, the wall is backed by the object's fill (hollow objects).
        thickness: (n,) m, the first layer's thickness along the ray: wall thickness of a
            hollow shell, else the chord through the solid.  NaN where no hit.
        wall: (n,) int index into ``materials`` of the first layer, -1 where no hit.
        backing: (n,) int index into ``materials`` of what lies behind it, -1 where no hit.
        label: (n,) int index into ``class_names``, -1 where no hit.
        hollow: (n,) bool, the hit object is a hollow shell (wall + fill/air).
    """

    hit: np.ndarray
    distance: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    obj: np.ndarray
    filled: np.ndarray
    thickness: np.ndarray
    wall: np.ndarray
    backing: np.ndarray
    label: np.ndarray
    hollow: np.ndarray


def _entry_exit(tc: np.ndarray, nc: np.ndarray, eps: float = 1e-10):
    """From candidate crossings (n, K) (NaN/inf = invalid) with normals (n, K, 3) return
    entry t, entry normal, exit t (next crossing after the entry)."""
    tc = np.where(np.isfinite(tc) & (tc > eps), tc, np.inf)
    order = np.argsort(tc, axis=1)
    ts = np.take_along_axis(tc, order, axis=1)
    t_in = ts[:, 0]
    idx = order[:, 0]
    n_in = nc[np.arange(len(tc)), idx]
    # exit: first candidate clearly beyond the entry (duplicates at edges/corners are skipped)
    later = np.where(ts > t_in[:, None] + 1e-9, ts, np.inf)
    t_out = later.min(axis=1) if ts.shape[1] > 1 else np.full(len(tc), np.inf)
    return t_in, n_in, t_out


def _perp_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = axis / np.linalg.norm(axis)
    tmp = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, tmp)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def _cast_cylinder(c: Cylinder, o: np.ndarray, d: np.ndarray):
    a = np.asarray(c.axis, float) / np.linalg.norm(c.axis)
    op = o - c.center
    oz, dz = op @ a, d @ a
    operp = op - oz[:, None] * a
    dperp = d - dz[:, None] * a
    A = np.einsum('ij,ij->i', dperp, dperp)
    B = 2 * np.einsum('ij,ij->i', operp, dperp)
    C = np.einsum('ij,ij->i', operp, operp) - c.radius ** 2
    disc = B * B - 4 * A * C
    ok = (disc >= 0) & (A > _EPS)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    with np.errstate(divide='ignore', invalid='ignore'):
        t1 = np.where(ok, (-B - sq) / (2 * A), np.nan)
        t2 = np.where(ok, (-B + sq) / (2 * A), np.nan)
        tcap0 = np.where(np.abs(dz) > _EPS, (0.0 - oz) / dz, np.nan)
        tcap1 = np.where(np.abs(dz) > _EPS, (c.height - oz) / dz, np.nan)
    cands, norms = [], []
    for t in (t1, t2):
        h = oz + t * dz
        t = np.where((h >= 0) & (h <= c.height), t, np.nan)
        rad = operp + np.nan_to_num(t)[:, None] * dperp
        cands.append(t)
        norms.append(rad / c.radius)
    for t, sgn in ((tcap0, -1.0), (tcap1, 1.0)):
        rad = operp + np.nan_to_num(t)[:, None] * dperp
        inside = np.einsum('ij,ij->i', rad, rad) <= c.radius ** 2 * (1 + 1e-12)
        cands.append(np.where(inside, t, np.nan))
        norms.append(np.broadcast_to(sgn * a, o.shape))
    t_in, n_in, t_out = _entry_exit(np.stack(cands, 1), np.stack(norms, 1))
    hit_pt = op + np.where(np.isfinite(t_in), t_in, 0.0)[:, None] * d
    level = hit_pt @ a
    return t_in, n_in, t_out, level


def _cast_box(b: Box, o: np.ndarray, d: np.ndarray):
    R = np.asarray(b.rotation, float)
    ol = (o - b.center) @ R
    dl = d @ R
    h = np.asarray(b.size, float) / 2
    cands, norms = [], []
    with np.errstate(divide='ignore', invalid='ignore'):
        for k in range(3):
            for sgn in (-1.0, 1.0):
                t = (sgn * h[k] - ol[:, k]) / dl[:, k]
                p = ol + np.nan_to_num(t, posinf=0.0, neginf=0.0)[:, None] * dl
                other = [j for j in range(3) if j != k]
                inside = np.all(np.abs(p[:, other]) <= h[other] * (1 + 1e-9) + 1e-15, axis=1)
                cands.append(np.where(inside & (np.abs(dl[:, k]) > _EPS), t, np.nan))
                nl = np.zeros(3)
                nl[k] = sgn
                norms.append(np.broadcast_to(R @ nl, o.shape))
    t_in, n_in, t_out = _entry_exit(np.stack(cands, 1), np.stack(norms, 1))
    hit_l = ol + np.where(np.isfinite(t_in), t_in, 0.0)[:, None] * dl
    level = hit_l[:, 2] + h[2]
    return t_in, n_in, t_out, level


def _points_in_polygon(x: np.ndarray, z: np.ndarray, poly: np.ndarray) -> np.ndarray:
    inside = np.zeros(x.shape, bool)
    n = len(poly)
    for k in range(n):
        (x1, z1), (x2, z2) = poly[k], poly[(k + 1) % n]
        if z1 == z2:
            continue
        cross = ((z1 > z) != (z2 > z))
        xi = x1 + (z - z1) * (x2 - x1) / (z2 - z1)
        inside ^= cross & (x < xi)
    return inside


def _cast_extrusion(e: Extrusion, o: np.ndarray, d: np.ndarray):
    R = np.asarray(e.rotation, float)
    ol = (o - e.center) @ R
    dl = d @ R
    poly = e.polygon()
    half = e.length / 2
    cands, norms = [], []
    ox, oy, oz = ol[:, 0], ol[:, 1], ol[:, 2]
    dx, dy, dz = dl[:, 0], dl[:, 1], dl[:, 2]
    n = len(poly)
    with np.errstate(divide='ignore', invalid='ignore'):
        for k in range(n):
            A, B = poly[k], poly[(k + 1) % n]
            ex, ez = B - A
            if ex == 0 and ez == 0:
                continue
            denom = dx * ez - dz * ex
            ax, az = A[0] - ox, A[1] - oz
            t = (ax * ez - az * ex) / denom
            s = (ax * dz - az * dx) / denom
            y = oy + t * dy
            ok = (np.abs(denom) > _EPS) & (s >= -1e-12) & (s <= 1 + 1e-12) & (np.abs(y) <= half)
            cands.append(np.where(ok, t, np.nan))
            nl = np.array([-ez, 0.0, ex]) / np.hypot(ex, ez)
            norms.append(np.broadcast_to(R @ nl, o.shape))
        for sgn in (-1.0, 1.0):
            t = (sgn * half - oy) / dy
            tt = np.nan_to_num(t, posinf=0.0, neginf=0.0)
            inside = _points_in_polygon(ox + tt * dx, oz + tt * dz, poly)
            cands.append(np.where(inside & (np.abs(dy) > _EPS), t, np.nan))
            norms.append(np.broadcast_to(R @ np.array([0.0, sgn, 0.0]), o.shape))
    t_in, n_in, t_out = _entry_exit(np.stack(cands, 1), np.stack(norms, 1))
    return t_in, n_in, t_out, np.zeros(len(o))


def _cast_one(obj: SceneObject, o: np.ndarray, d: np.ndarray):
    if isinstance(obj, Cylinder):
        return _cast_cylinder(obj, o, d)
    if isinstance(obj, Box):
        return _cast_box(obj, o, d)
    if isinstance(obj, Extrusion):
        return _cast_extrusion(obj, o, d)
    raise TypeError(f'unknown object type {type(obj).__name__}')


def cast_rays(objects: list[SceneObject], origins: np.ndarray, directions: np.ndarray,
              materials: list[str], class_names: list[str]) -> RayHits:
    """Cast n rays against all objects; the nearest hit wins.

    Args:
        objects: scene objects.
        origins: (n, 3) ray origins in {B} [m].
        directions: (n, 3) ray directions in {B} (normalised here).
        materials: material name list; ``wall``/``backing`` index into it (must hold 'air' and
            every material used by the objects).
        class_names: class list; ``label`` indexes into it.
    Returns:
        ``RayHits``.
    """
    o = np.atleast_2d(np.asarray(origins, float))
    d = np.atleast_2d(np.asarray(directions, float))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    n = len(o)
    best = np.full(n, np.inf)
    normal = np.full((n, 3), np.nan)
    obj = np.full(n, -1)
    chord = np.full(n, np.nan)
    level = np.zeros(n)
    for k, ob in enumerate(objects):
        t_in, n_in, t_out, lev = _cast_one(ob, o, d)
        closer = t_in < best
        best = np.where(closer, t_in, best)
        normal[closer] = n_in[closer]
        obj[closer] = k
        with np.errstate(invalid='ignore'):
            chord[closer] = (t_out - t_in)[closer]
        level[closer] = lev[closer]
    hit = np.isfinite(best)
    point = np.where(hit[:, None], o + np.where(hit, best, 0.0)[:, None] * d, np.nan)
    # per-object lookup tables
    mi = {m: i for i, m in enumerate(materials)}
    ci = {c: i for i, c in enumerate(class_names)}
    K = len(objects)
    thick_t = np.zeros(K)
    hollow_t = np.zeros(K, bool)
    wall_t = np.zeros(K, int)
    back_fill_t = np.zeros(K, int)
    lab_fill_t = np.zeros(K, int)
    lab_air_t = np.zeros(K, int)
    flev_t = np.zeros(K)
    for k, ob in enumerate(objects):
        hollow_t[k] = ob.hollow
        thick_t[k] = ob.wall_thickness
        wall_t[k] = mi[ob.surface_material]
        back_fill_t[k] = mi[ob.fill] if (ob.hollow and ob.fill) else mi['air']
        lab_fill_t[k] = ci.get(ob.class_label(True), -1)
        lab_air_t[k] = ci.get(ob.class_label(False), -1)
        flev_t[k] = ob.fill_level if (ob.hollow and ob.fill) else -np.inf
    oi = np.where(hit, obj, 0)
    filled = hit & hollow_t[oi] & (level <= flev_t[oi] + 1e-12)
    thickness = np.where(hollow_t[oi], thick_t[oi], chord)
    thickness = np.where(hit, thickness, np.nan)
    wall = np.where(hit, wall_t[oi], -1)
    backing = np.where(hit, np.where(filled, back_fill_t[oi], mi['air']), -1)
    label = np.where(hit, np.where(filled, lab_fill_t[oi], lab_air_t[oi]), -1)
    normal[~hit] = np.nan
    return RayHits(hit=hit, distance=best, point=point, normal=normal, obj=obj, filled=filled,
                   thickness=thickness, wall=wall, backing=backing, label=label,
                   hollow=hit & hollow_t[oi])


# ----------------------------------------------------------------------------- distances

def _dist_cylinder(c: Cylinder, p: np.ndarray) -> np.ndarray:
    a = np.asarray(c.axis, float) / np.linalg.norm(c.axis)
    q = p - c.center
    h = q @ a
    rho = np.linalg.norm(q - h[:, None] * a, axis=1)
    # 2D distance to the boundary of the rectangle [0, r] x [0, H] in (rho, h), excluding rho=0
    qr = rho - c.radius
    qh = np.abs(h - c.height / 2) - c.height / 2
    outside = np.hypot(np.maximum(qr, 0), np.maximum(qh, 0))
    inside = -np.maximum(qr, qh)
    return np.where((qr > 0) | (qh > 0), outside, inside)


def _dist_box(b: Box, p: np.ndarray) -> np.ndarray:
    ql = np.abs((p - b.center) @ np.asarray(b.rotation, float)) - np.asarray(b.size, float) / 2
    outside = np.linalg.norm(np.maximum(ql, 0), axis=1)
    inside = -ql.max(axis=1)
    return np.where(np.any(ql > 0, axis=1), outside, inside)


def _seg_dist2d(x, z, A, B):
    ex, ez = B - A
    L2 = ex * ex + ez * ez
    s = np.clip(((x - A[0]) * ex + (z - A[1]) * ez) / L2, 0.0, 1.0) if L2 > 0 else 0.0
    return np.hypot(x - (A[0] + s * ex), z - (A[1] + s * ez))


def _dist_extrusion(e: Extrusion, p: np.ndarray) -> np.ndarray:
    ql = (p - e.center) @ np.asarray(e.rotation, float)
    x, y, z = ql[:, 0], ql[:, 1], ql[:, 2]
    poly = e.polygon()
    half = e.length / 2
    d2 = np.full(len(p), np.inf)
    for k in range(len(poly)):
        d2 = np.minimum(d2, _seg_dist2d(x, z, poly[k], poly[(k + 1) % len(poly)]))
    dy_out = np.maximum(np.abs(y) - half, 0.0)
    side = np.hypot(d2, dy_out)
    inside = _points_in_polygon(x, z, poly)
    cap = np.where(inside, np.abs(np.abs(y) - half), np.inf)
    return np.minimum(side, cap)


def distance_to_surface(objects: list[SceneObject], points: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (N,) [m] from points (N, 3) in {B} to the nearest outer surface
    of any object."""
    p = np.atleast_2d(np.asarray(points, float))
    out = np.full(len(p), np.inf)
    for ob in objects:
        if isinstance(ob, Cylinder):
            dd = _dist_cylinder(ob, p)
        elif isinstance(ob, Box):
            dd = _dist_box(ob, p)
        else:
            dd = _dist_extrusion(ob, p)
        out = np.minimum(out, dd)
    return out
