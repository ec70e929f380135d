"""YAML scene loading and validation (SPEC §6) -> dataclasses (no rclpy).

A scene describes objects on the turntable (frame {B}), the scan trajectories, and optional
``sensor:`` / ``rig:`` blocks overriding the simulator defaults.  Every validation error is a
``SceneError`` (a ``ValueError``) whose message names the offending key path and value, e.g.
``objects[1] ('block').radius: must be > 0, got -0.01``.  The full key reference is in
docs/simulator.md.

Class list (``Scene.class_names``): the optional top-level ``classes:`` list if given (it must
contain every class the objects can produce), else the order of first appearance: objects in
file order, and within a hollow object ``wall|fill`` before ``wall|air``; duplicates dropped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .geometry import (
    Box,
    Cylinder,
    Extrusion,
    RayHits,
    SceneObject,
    cast_rays,
    distance_to_surface,
    rotation_from_deg,
)
from .materials import MATERIALS
from .rig import RigParams, forward, inverse, theta_for_beam
from .signals import SensorModel

__all__ = ['SceneError', 'Scene', 'LineScan', 'TurntableScan', 'Scan', 'load_scene',
           'scene_from_dict', 'scene_path', 'replace_sensor', 'SCENE_NAMES']

SCENE_NAMES = ['aluminum_slot', 'water_bottle', 'coke_bottle', 'multi_material_blocks',
               'wire_cutter', 'conditioner_bottle', 'eraser']


class SceneError(ValueError):
    """Invalid scene; the message names the key path and the bad value."""


# ----------------------------------------------------------------------------- scans

@dataclass
class LineScan:
    """Linear-stage scan: the sensor moves start -> end in {B} (turntable fixed at angle_deg),
    beam fixed (unit, in {B})."""

    start: np.ndarray
    end: np.ndarray
    beam: np.ndarray
    points: int
    angle_deg: float = 0.0
    allow_miss: bool = False

    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Planned positions (n, 3), beams (n, 3) in {B} and turntable angles (n,) [rad]."""
        s = np.linspace(0.0, 1.0, self.points)[:, None]
        p = self.start + s * (self.end - self.start)
        v = np.tile(self.beam, (self.points, 1))
        return p, v, np.full(self.points, np.deg2rad(self.angle_deg))


@dataclass
class TurntableScan:
    """Turntable scan: in {B} the sensor circles the axis at ``radius`` and ``height`` looking
    at the axis, at the angles ``angles`` [deg] (the position angle in {B})."""

    radius: float
    height: float
    angles: np.ndarray
    points: int
    allow_miss: bool = False

    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        a = np.deg2rad(self.angles)
        p = np.column_stack([self.radius * np.cos(a), self.radius * np.sin(a),
                             np.full(len(a), self.height)])
        v = np.column_stack([-np.cos(a), -np.sin(a), np.zeros(len(a))])
        return p, v, None  # theta from the rig's stage beam


Scan = LineScan | TurntableScan


# ----------------------------------------------------------------------------- scene

@dataclass
class Scene:
    """A validated scene.  Positions in {B} [m]."""

    name: str
    frame_id: str
    sound_speed: float
    seed: int
    objects: list[SceneObject]
    scans: list[Scan]
    sensor: SensorModel = field(default_factory=SensorModel)
    rig: RigParams = field(default_factory=RigParams)
    pulse_rate: float = 100.0          # Hz
    start_stamp: float = 1.7e9         # s (epoch) of seq 0
    variability: float = 1.0           # scales every per-pulse jitter of the sensor model
    class_names: list[str] = field(default_factory=list)
    materials: list[str] = field(default_factory=list)   # 'air' first

    @staticmethod
    def load(path: str | Path, check_range: bool = True) -> Scene:
        """Same as ``load_scene``."""
        return load_scene(path, check_range)

    @staticmethod
    def from_dict(d: Any, name: str = 'scene', check_range: bool = True) -> Scene:
        """Same as ``scene_from_dict``."""
        return scene_from_dict(d, name, check_range)

    # --------------------------------------------------------------- queries
    @property
    def n_points(self) -> int:
        """Total scan points N (one pulse each)."""
        return int(sum(s.points for s in self.scans))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Ray cast against the scene (see ``geometry.cast_rays``)."""
        return cast_rays(self.objects, origins, directions, self.materials, self.class_names)

    def distance_to_surface(self, points: np.ndarray) -> np.ndarray:
        """Exact Euclidean distance (N,) [m] from points (N, 3) in {B} to the true surface."""
        return distance_to_surface(self.objects, points)

    def planned_encoders(self) -> tuple[np.ndarray, np.ndarray]:
        """True (commanded) encoder readings (N, 4) and scan ids (N,) of every scan point."""
        enc, sid = [], []
        for k, sc in enumerate(self.scans):
            p, v, th = sc.poses()
            if th is None:
                th = np.array([theta_for_beam(vv, self.rig) for vv in v])
            enc.append(inverse(p, th, self.rig))
            sid.append(np.full(sc.points, k, np.uint32))
        return np.vstack(enc), np.concatenate(sid)

    def planned_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free sensor positions (N, 3), beams (N, 3) in {B}, scan ids (N,)."""
        enc, sid = self.planned_encoders()
        p, _, v, _ = forward(enc, self.rig)
        return p, v, sid

    def check_range(self) -> None:
        """Raise ``SceneError`` if a scan point's centre ray misses (unless the scan allows
        it) or its stand-off lies outside the working range."""
        p, v, sid = self.planned_poses()
        hits = self.cast(p, v)
        lo, hi = self.sensor.min_standoff, self.sensor.max_standoff
        start = 0
        for k, sc in enumerate(self.scans):
            for j in range(sc.points):
                i = start + j
                if not hits.hit[i]:
                    if not sc.allow_miss:
                        raise SceneError(f'scans[{k}] point {j}: the beam from '
                                         f'{np.round(p[i], 5).tolist()} along '
                                         f'{np.round(v[i], 4).tolist()} hits no object '
                                         f'(set allow_miss: true to permit)')
                    continue
                d = hits.distance[i]
                if not lo - 1e-9 <= d <= hi + 1e-9:
                    raise SceneError(f'scans[{k}] point {j}: stand-off {d * 1e3:.2f} mm is '
                                     f'outside the working range {lo * 1e3:g}-{hi * 1e3:g} mm')
            start += sc.points


# ----------------------------------------------------------------------------- parsing

_OBJ_KEYS = {'name', 'shape', 'center', 'axis', 'radius', 'height', 'size', 'rotation_deg',
             'profile', 'length', 'depth', 'material', 'wall', 'fill', 'variability'}
_TOP_KEYS = {'name', 'frame_id', 'sound_speed', 'seed', 'objects', 'scans', 'sensor', 'rig',
             'pulse_rate', 'start_stamp', 'variability', 'classes', 'description'}
_RIG_KEYS = {'axis', 'mount', 'beam', 'sigma_xyz', 'sigma_theta_deg', 'sigma_beam_deg'}


def _fail(ctx: str, msg: str) -> SceneError:
    return SceneError(f'{ctx}: {msg}')


def _req(d: dict, key: str, ctx: str) -> Any:
    if key not in d:
        raise _fail(ctx, f'missing required key {key!r}')
    return d[key]


def _num(v: Any, ctx: str, *, pos: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(ctx, f'must be a number, got {v!r}')
    x = float(v)
    if not np.isfinite(x):
        raise _fail(ctx, f'must be finite, got {v!r}')
    if pos and x <= 0:
        raise _fail(ctx, f'must be > 0, got {v!r}')
    if nonneg and x < 0:
        raise _fail(ctx, f'must be >= 0, got {v!r}')
    return x


def _vec(v: Any, ctx: str, n: int = 3, *, unit: bool = False) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise _fail(ctx, f'must be a list of {n} numbers, got {v!r}')
    a = np.array([_num(x, ctx) for x in v])
    if unit:
        nrm = np.linalg.norm(a)
        if nrm < 1e-12:
            raise _fail(ctx, f'must be a non-zero vector, got {v!r}')
        a = a / nrm
    return a


def _material(v: Any, ctx: str) -> str:
    if not isinstance(v, str) or v not in MATERIALS:
        raise _fail(ctx, f'unknown material {v!r}; known: {", ".join(sorted(MATERIALS))}')
    return v


def _int(v: Any, ctx: str, minimum: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise _fail(ctx, f'must be an integer >= {minimum}, got {v!r}')
    return int(v)


def _parse_object(d: Any, k: int) -> SceneObject:
    ctx0 = f'objects[{k}]'
    if not isinstance(d, dict):
        raise _fail(ctx0, f'must be a mapping, got {d!r}')
    name = str(d.get('name', f'object{k}'))
    ctx = f"{ctx0} ({name!r})"
    bad = set(d) - _OBJ_KEYS
    if bad:
        raise _fail(ctx, f'unknown key(s) {sorted(bad)}; allowed: {sorted(_OBJ_KEYS)}')
    shape = _req(d, 'shape', ctx)
    if shape not in ('cylinder', 'box', 'extrusion'):
        raise _fail(f'{ctx}.shape', f'must be one of cylinder, box, extrusion, got {shape!r}')
    common: dict[str, Any] = {'name': name}
    common['variability'] = _num(d.get('variability', 1.0), f'{ctx}.variability', nonneg=True)
    has_wall = 'wall' in d
    if has_wall == ('material' in d):
        raise _fail(ctx, "needs exactly one of 'material' (solid) or 'wall' (hollow shell)")
    if has_wall:
        if shape == 'extrusion':
            raise _fail(f'{ctx}.wall', 'an extrusion is always solid; use material')
        w = d['wall']
        if not isinstance(w, dict):
            raise _fail(f'{ctx}.wall', f'must be a mapping {{material, thickness}}, got {w!r}')
        common['wall'] = _material(_req(w, 'material', f'{ctx}.wall'), f'{ctx}.wall.material')
        common['wall_thickness'] = _num(_req(w, 'thickness', f'{ctx}.wall'),
                                        f'{ctx}.wall.thickness', pos=True)
        if 'fill' in d and d['fill'] is not None:
            fl = d['fill']
            if not isinstance(fl, dict):
                raise _fail(f'{ctx}.fill', f'must be a mapping {{material, level}}, got {fl!r}')
            common['fill'] = _material(_req(fl, 'material', f'{ctx}.fill'),
                                       f'{ctx}.fill.material')
            common['fill_level'] = _num(_req(fl, 'level', f'{ctx}.fill'), f'{ctx}.fill.level',
                                        nonneg=True)
    else:
        if 'fill' in d:
            raise _fail(f'{ctx}.fill', "a solid object cannot have a fill; use 'wall'")
        common['material'] = _material(d['material'], f'{ctx}.material')
    rot = (rotation_from_deg(_vec(d['rotation_deg'], f'{ctx}.rotation_deg'))
           if 'rotation_deg' in d else np.eye(3))
    if shape == 'cylinder':
        if 'rotation_deg' in d:
            raise _fail(f'{ctx}.rotation_deg', "a cylinder is oriented by 'axis'")
        ob: SceneObject = Cylinder(
            **common,
            center=_vec(d.get('center', [0, 0, 0]), f'{ctx}.center'),
            axis=_vec(d.get('axis', [0, 0, 1]), f'{ctx}.axis', unit=True),
            radius=_num(_req(d, 'radius', ctx), f'{ctx}.radius', pos=True),
            height=_num(_req(d, 'height', ctx), f'{ctx}.height', pos=True))
        if ob.hollow and ob.wall_thickness >= ob.radius:
            raise _fail(f'{ctx}.wall.thickness',
                        f'must be smaller than the radius {ob.radius}, got {ob.wall_thickness}')
    elif shape == 'box':
        size = _vec(_req(d, 'size', ctx), f'{ctx}.size')
        if np.any(size <= 0):
            raise _fail(f'{ctx}.size', f'every edge must be > 0, got {d["size"]!r}')
        ob = Box(**common, center=_vec(d.get('center', [0, 0, 0]), f'{ctx}.center'),
                 size=size, rotation=rot)
        if ob.hollow and 2 * ob.wall_thickness >= size.min():
            raise _fail(f'{ctx}.wall.thickness', f'too thick for size {size.tolist()}')
    else:
        prof = _req(d, 'profile', ctx)
        if (not isinstance(prof, list) or len(prof) < 2
                or not all(isinstance(p, (list, tuple)) and len(p) == 2 for p in prof)):
            raise _fail(f'{ctx}.profile', f'must be a list of >= 2 [x, z] pairs, got {prof!r}')
        pa = np.array([[_num(x, f'{ctx}.profile'), _num(z, f'{ctx}.profile')] for x, z in prof])
        if np.any(np.diff(pa[:, 0]) < 0):
            raise _fail(f'{ctx}.profile', f'x must be non-decreasing, got {prof!r}')
        if pa[-1, 0] <= pa[0, 0]:
            raise _fail(f'{ctx}.profile', f'must span a positive x range, got {prof!r}')
        ob = Extrusion(**common, profile=pa,
                       length=_num(_req(d, 'length', ctx), f'{ctx}.length', pos=True),
                       depth=_num(d.get('depth', 0.01), f'{ctx}.depth', pos=True),
                       center=_vec(d.get('center', [0, 0, 0]), f'{ctx}.center'), rotation=rot)
    if ob.hollow and ob.fill is None:
        ob.fill_level = 0.0
    return ob


def _parse_scan(d: Any, k: int) -> Scan:
    ctx = f'scans[{k}]'
    if not isinstance(d, dict):
        raise _fail(ctx, f'must be a mapping, got {d!r}')
    typ = _req(d, 'type', ctx)
    allow = bool(d.get('allow_miss', False))
    pts = _int(_req(d, 'points', ctx), f'{ctx}.points')
    if typ == 'line':
        bad = set(d) - {'type', 'start', 'end', 'beam', 'points', 'angle_deg', 'allow_miss'}
        if bad:
            raise _fail(ctx, f'unknown key(s) {sorted(bad)} for a line scan')
        return LineScan(start=_vec(_req(d, 'start', ctx), f'{ctx}.start'),
                        end=_vec(_req(d, 'end', ctx), f'{ctx}.end'),
                        beam=_vec(_req(d, 'beam', ctx), f'{ctx}.beam', unit=True),
                        points=pts, angle_deg=_num(d.get('angle_deg', 0.0), f'{ctx}.angle_deg'),
                        allow_miss=allow)
    if typ == 'turntable':
        bad = set(d) - {'type', 'radius', 'height', 'angles_deg', 'points', 'allow_miss'}
        if bad:
            raise _fail(ctx, f'unknown key(s) {sorted(bad)} for a turntable scan')
        ang = _req(d, 'angles_deg', ctx)
        if not isinstance(ang, list) or len(ang) < 1:
            raise _fail(f'{ctx}.angles_deg', f'must be a list of angles, got {ang!r}')
        a = np.array([_num(x, f'{ctx}.angles_deg') for x in ang])
        if len(a) == 2 and pts != 2:
            a = np.linspace(a[0], a[1], pts)
        elif len(a) != pts:
            raise _fail(f'{ctx}.angles_deg', f'give [start, end] or exactly points={pts} '
                        f'angles, got {len(a)}')
        return TurntableScan(radius=_num(_req(d, 'radius', ctx), f'{ctx}.radius', pos=True),
                             height=_num(_req(d, 'height', ctx), f'{ctx}.height'),
                             angles=a, points=pts, allow_miss=allow)
    raise _fail(f'{ctx}.type', f'must be line or turntable, got {typ!r}')


def _parse_sensor(d: Any) -> SensorModel:
    if d is None:
        return SensorModel()
    if not isinstance(d, dict):
        raise _fail('sensor', f'must be a mapping, got {d!r}')
    names = SensorModel.field_names()
    kw: dict[str, Any] = {}
    for key, val in d.items():
        if key not in names:
            raise _fail('sensor', f'unknown key {key!r}; allowed: {", ".join(names)}')
        if key in ('n_samples', 'fft_pad', 'beam_rays', 'reverb_terms'):
            kw[key] = _int(val, f'sensor.{key}', minimum=0 if key == 'reverb_terms' else 1)
        else:
            kw[key] = _num(val, f'sensor.{key}', nonneg=True)
    m = SensorModel(**kw)
    if m.beam_rays not in (1, 7):
        raise _fail('sensor.beam_rays', f'must be 1 or 7, got {m.beam_rays}')
    if m.min_standoff >= m.max_standoff:
        raise _fail('sensor.min_standoff', 'must be < max_standoff')
    return m


def _parse_rig(d: Any, scans: list[Scan]) -> RigParams:
    d = d or {}
    if not isinstance(d, dict):
        raise _fail('rig', f'must be a mapping, got {d!r}')
    bad = set(d) - _RIG_KEYS
    if bad:
        raise _fail('rig', f'unknown key(s) {sorted(bad)}; allowed: {sorted(_RIG_KEYS)}')
    kw: dict[str, Any] = {}
    for key in ('axis', 'mount'):
        if key in d:
            kw[key] = _vec(d[key], f'rig.{key}')
    if 'sigma_xyz' in d:
        v = d['sigma_xyz']
        kw['sigma_xyz'] = (np.full(3, _num(v, 'rig.sigma_xyz', nonneg=True))
                           if not isinstance(v, list) else _vec(v, 'rig.sigma_xyz'))
    if 'sigma_theta_deg' in d:
        kw['sigma_theta'] = np.deg2rad(_num(d['sigma_theta_deg'], 'rig.sigma_theta_deg',
                                            nonneg=True))
    if 'sigma_beam_deg' in d:
        kw['sigma_beam'] = np.deg2rad(_num(d['sigma_beam_deg'], 'rig.sigma_beam_deg',
                                           nonneg=True))
    # stage beam: given, else implied by the first scan (one mount per scene)
    if 'beam' in d:
        kw['beam'] = _vec(d['beam'], 'rig.beam', unit=True)
    elif scans:
        s0 = scans[0]
        if isinstance(s0, LineScan):
            th = np.deg2rad(s0.angle_deg)
            c, s = np.cos(th), np.sin(th)
            kw['beam'] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ s0.beam
        else:
            kw['beam'] = np.array([-1.0, 0.0, 0.0])
    rig = RigParams(**kw)
    for k, sc in enumerate(scans):
        _, v, th = sc.poses()
        if th is None:
            if abs(rig.beam[2]) > 1e-9:
                raise _fail(f'scans[{k}]', 'a turntable scan needs a horizontal stage beam, '
                            f'but the mount beam is {np.round(rig.beam, 4).tolist()}')
            continue
        vb_expected = np.array([[np.cos(th[0]), np.sin(th[0]), 0],
                                [-np.sin(th[0]), np.cos(th[0]), 0], [0, 0, 1]]) @ rig.beam
        if np.linalg.norm(vb_expected - v[0]) > 1e-6:
            raise _fail(f'scans[{k}].beam',
                        f'{np.round(v[0], 4).tolist()} at angle_deg={np.rad2deg(th[0]):g} needs '
                        f'another sensor mount than the scene\'s stage beam '
                        f'{np.round(rig.beam, 4).tolist()} (one mount per scene)')
    return rig


def _class_list(objects: list[SceneObject], given: Any) -> list[str]:
    derived: list[str] = []
    for ob in objects:
        for c in ob.class_labels():
            if c not in derived:
                derived.append(c)
    if given is None:
        return derived
    if not isinstance(given, list) or not all(isinstance(c, str) for c in given):
        raise _fail('classes', f'must be a list of class names, got {given!r}')
    missing = [c for c in derived if c not in given]
    if missing:
        raise _fail('classes', f'misses {missing} that the objects produce; got {given!r}')
    return list(given)


def scene_from_dict(d: Any, name: str = 'scene', check_range: bool = True) -> Scene:
    """Validate a parsed YAML mapping and build a ``Scene``."""
    if not isinstance(d, dict):
        raise SceneError(f'scene: must be a mapping, got {type(d).__name__}')
    bad = set(d) - _TOP_KEYS
    if bad:
        raise _fail('scene', f'unknown key(s) {sorted(bad)}; allowed: {sorted(_TOP_KEYS)}')
    objs_raw = _req(d, 'objects', 'scene')
    if not isinstance(objs_raw, list) or not objs_raw:
        raise _fail('objects', f'must be a non-empty list, got {objs_raw!r}')
    scans_raw = _req(d, 'scans', 'scene')
    if not isinstance(scans_raw, list) or not scans_raw:
        raise _fail('scans', f'must be a non-empty list, got {scans_raw!r}')
    objects = [_parse_object(o, k) for k, o in enumerate(objs_raw)]
    names = [o.name for o in objects]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _fail('objects', f'duplicate object name(s) {dup}')
    scans = [_parse_scan(s, k) for k, s in enumerate(scans_raw)]
    seed = d.get('seed', 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail('seed', f'must be a non-negative integer, got {seed!r}')
    mats = ['air']
    for ob in objects:
        for m in (ob.material, ob.wall, ob.fill):
            if m and m not in mats:
                mats.append(m)
    scene = Scene(
        name=str(d.get('name', name)),
        frame_id=str(d.get('frame_id', 'base')),
        sound_speed=_num(d.get('sound_speed', 343.0), 'sound_speed', pos=True),
        seed=seed, objects=objects, scans=scans,
        sensor=_parse_sensor(d.get('sensor')),
        rig=_parse_rig(d.get('rig'), scans),
        pulse_rate=_num(d.get('pulse_rate', 100.0), 'pulse_rate', pos=True),
        start_stamp=_num(d.get('start_stamp', 1.7e9), 'start_stamp', nonneg=True),
        variability=_num(d.get('variability', 1.0), 'variability', nonneg=True),
        class_names=_class_list(objects, d.get('classes')),
        materials=mats)
    if check_range:
        scene.check_range()
    return scene


def load_scene(path: str | Path, check_range: bool = True) -> Scene:
    """Load and validate a scene YAML file (name = file stem)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise SceneError(f'{p}: not valid YAML: {exc}') from exc
    return scene_from_dict(data, name=p.stem, check_range=check_range)


def scene_path(name: str) -> Path:
    """Path of a shipped scene by name (source tree or installed share directory)."""
    here = Path(__file__).resolve().parent.parent / 'scenes' / f'{name}.yaml'
    if here.exists():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('dmdsm_driver')) / 'scenes' / f'{name}.yaml'
    except Exception:  # noqa: BLE001 - not in a ROS environment
        return here


def replace_sensor(scene: Scene, **kw: Any) -> Scene:
    """Copy of ``scene`` with sensor-model fields replaced (for experiments/tests)."""
    return dataclasses.replace(scene, sensor=dataclasses.replace(scene.sensor, **kw))


