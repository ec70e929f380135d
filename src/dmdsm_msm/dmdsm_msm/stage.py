"""The MSM stage: BOSS distributions per pulse + fused positions -> the labelled map M.

Shared by ``msm_node`` and ``dmdsm process``. Per pulse, :meth:`MSMStage.classify` turns the
voltage series into the MSL distribution a_i (row-independent: the same a_i whatever batch
the pulse is in). :meth:`MSMStage.build_map` takes every scan point (sorted by seq, so the
live node and the offline path see the same order), runs LNF + MBS + SVM
(:func:`dmdsm_msm.mbs.msm_labels`) and labels the interpolated contour points by the
hyperplanes (eq. 13). No rclpy.

Map rows (:func:`map_dtype`): x y z, covariance, ``label`` (index into the ClassSet),
``confidence`` (max probability), ``prob_0 .. prob_{H-1}``, ``modality`` (0 interpolated,
1 OA, 2 US, 3 fused), ``seq``, ``scan_id``, and ``bcc`` (1 where MBS undid LNF). Interpolated
points carry the final distribution of their nearest scan point.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from dmdsm_common.pointcloud import COV_FIELDS, make_dtype, xyz
from dmdsm_msm.mbs import Hyperplane, MBSConfig, MBSResult, msm_labels

#: The three scan-point fields carried over from the fused rows into the map.
_PASS = ('x', 'y', 'z', *COV_FIELDS)

#: Fields the map needs from a /dmdsm/fusion/points cloud.
FUSED_FIELDS = (*_PASS, 'modality', 'seq', 'scan_id')

#: Fields the map needs from a /dmdsm/fusion/contour cloud.
CONTOUR_FIELDS = (*_PASS, 'nx', 'ny', 'nz', 'band', 'modality', 'seq', 'scan_id')

SEQ_LIMIT = 2 ** 32  # the clouds carry seq as UINT32


def validate_cloud_rows(rows: np.ndarray, fields: tuple[str, ...],
                        finite: tuple[str, ...] = ('x', 'y', 'z')) -> str | None:
    """Why decoded cloud rows cannot enter the map, or None if they can.

    Checked: every field of ``fields`` present and scalar (PointField count 1); the fields of
    ``finite`` (and, for fused points, the covariance) finite; seq a whole number in
    [0, 2**32); modality 0 (interpolated), 1 (OA), 2 (US) or 3 (fused).
    """
    names = rows.dtype.names or ()
    missing = [f for f in fields if f not in names]
    if missing:
        return f"cloud lacks fields {', '.join(missing)}"
    multi = [f for f in fields if rows.dtype[f].shape != ()]
    if multi:
        return f"fields {', '.join(multi)} have count > 1 (expected one value per point)"
    if rows.size == 0:
        return None
    bad = [f for f in finite if not np.all(np.isfinite(rows[f]))]
    if bad:
        return f"non-finite values in {', '.join(bad)}"
    seq = rows['seq']
    whole = seq.dtype.kind != 'f' or bool(np.all(np.isfinite(seq)) and np.all(seq == np.round(seq)))
    if not whole:
        return 'seq must be a whole number'
    if np.any(seq < 0) or np.any(seq >= SEQ_LIMIT):
        return f'seq outside [0, 2**32): {seq.min()} .. {seq.max()}'
    modality = rows['modality']
    if not np.all(np.isin(modality, (0, 1, 2, 3))):
        return f'modality must be 0..3, got {sorted(set(modality.tolist()))}'
    return None


def map_dtype(n_classes: int) -> np.dtype:
    """Fields of /dmdsm/msm/map for ``n_classes`` classes (SPEC §5 plus scan_id, bcc)."""
    return make_dtype([('x', np.float32), ('y', np.float32), ('z', np.float32),
                       *((name, np.float32) for name in COV_FIELDS),
                       ('label', np.uint32), ('confidence', np.float32),
                       *((f'prob_{h}', np.float32) for h in range(n_classes)),
                       ('modality', np.uint8), ('seq', np.uint32), ('scan_id', np.uint32),
                       ('bcc', np.uint8)])


def shipped_model_dir() -> Path:
    """Directory of the shipped models (installed share or source tree)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory('dmdsm_msm')) / 'config'
        if path.is_dir():
            return path
    except Exception:  # noqa: BLE001 - not installed: the source tree
        pass
    return Path(__file__).resolve().parents[1] / 'config'


def resolve_model(name_or_path: str) -> Path:
    """A model file path, or the name of a shipped model (``<name>.model.npz``)."""
    path = Path(name_or_path)
    if path.suffix == '.npz' or path.exists():
        return path
    return shipped_model_dir() / f'{name_or_path}.model.npz'


def class_names_of(model: Any) -> list[str]:
    """Class names of a fitted classifier, in probability-column order."""
    return [str(c) for c in getattr(model, 'class_names_', model.classes_)]


def model_for_classes(wanted: list[str]) -> Path | None:
    """The shipped model whose class list equals ``wanted`` (None if there is none), found
    by the files' headers alone; the caller loads (and fully validates) the one it takes."""
    from dmdsm_msm.model_io import read_class_names

    for path in sorted(shipped_model_dir().glob('*.model.npz')):
        try:
            if read_class_names(path) == list(wanted):
                return path
        except Exception:  # noqa: BLE001 - an unreadable header is not a match
            continue
    return None


@dataclass
class MapResult:
    """The labelled map and its boundaries."""

    rows: np.ndarray                       # map_dtype(H) rows: scan points, then interpolated
    hyperplanes: list[Hyperplane] = field(default_factory=list)
    result: MBSResult | None = None


class MSMStage:
    """BOSS classification + LNF + MBS for one object scan."""

    def __init__(self, model: Any, config: MBSConfig | None = None) -> None:
        self.model = model
        self.config = config or MBSConfig()
        self.class_names = class_names_of(model)

    @property
    def n_classes(self) -> int:
        return len(self.class_names)

    def classify(self, voltage: np.ndarray) -> np.ndarray:
        """MSL distributions a_i (N, H) of voltage series (N, M) [V]; rows sum to 1."""
        v = np.asarray(voltage, dtype=np.float32)
        if v.ndim == 1:
            v = v[None, :]
        return np.asarray(self.model.predict_proba(v), dtype=np.float64)

    def build_map(self, fused: np.ndarray, probs: np.ndarray,
                  contour: np.ndarray | None = None) -> MapResult:
        """The labelled map from scan points and their a_i.

        Args:
            fused: FUSED_DTYPE rows (x, y, z, covariance, modality, seq, scan_id), any order.
            probs: (len(fused), H) a_i of those rows.
            contour: CONTOUR_DTYPE rows; its modality-0 (interpolated) rows are labelled by
                the hyperplanes. None or empty: scan points only.
        """
        return build_map(self.config, self.n_classes, fused, probs, contour)


def build_map(config: MBSConfig, n_classes: int, fused: np.ndarray, probs: np.ndarray,
              contour: np.ndarray | None = None) -> MapResult:
    """:meth:`MSMStage.build_map` without the classifier (what a map child process gets:
    the MBS configuration and the class count, not the model)."""
    dt = map_dtype(n_classes)
    order = np.argsort(fused['seq'], kind='stable')
    fused, probs = fused[order], np.asarray(probs, np.float64)[order]
    interp = (contour[contour['modality'] == 0] if contour is not None and contour.size
              else None)
    x = xyz(fused)
    x_extra = xyz(interp) if interp is not None else np.zeros((0, 3))
    res = msm_labels(x, probs, x_extra, config)
    rows = np.zeros(len(fused) + len(x_extra), dt)
    n = len(fused)
    for name in _PASS:
        rows[name][:n] = fused[name]
        if interp is not None:
            rows[name][n:] = interp[name]
    final = res.probabilities
    if len(x_extra) and n:
        _, near = cKDTree(x).query(x_extra)
        extra_probs = final[near]
    else:
        extra_probs = np.zeros((len(x_extra), n_classes))
    all_probs = np.concatenate([final, extra_probs]) if len(x_extra) else final
    rows['label'] = np.concatenate([res.labels, res.labels_extra]).astype(np.uint32)
    rows['confidence'] = all_probs.max(axis=1) if len(rows) else 0
    for h in range(n_classes):
        rows[f'prob_{h}'] = all_probs[:, h]
    rows['modality'][:n] = fused['modality']
    rows['seq'][:n] = fused['seq']
    rows['scan_id'][:n] = fused['scan_id']
    if interp is not None:
        rows['seq'][n:] = interp['seq']
        rows['scan_id'][n:] = interp['scan_id']
    if res.bcc_member is not None and res.bcc_member.size:
        rows['bcc'][:n] = res.bcc_member.astype(np.uint8)
    return MapResult(rows, list(res.hyperplanes), res)


def mbs_config(values: dict[str, Any]) -> MBSConfig:
    """MBSConfig from resolved parameter values (see :data:`dmdsm_msm.params.TABLE`)."""
    scale = values['lnf.scale']
    return MBSConfig(use_lnf=values['lnf.enable'], use_mbs=values['mbs.enable'],
                     lnf_n=values['lnf.n'], lnf_scale=scale if scale > 0 else None,
                     lnf_rule=values['lnf.rule'], lnf_beta=values['lnf.beta'],
                     k_c=values['mbs.k_c'], k_s=values['mbs.k_s'], lam=values['mbs.lambda'],
                     dist_scale=values['mbs.dist_scale'],
                     restore_min=values['mbs.restore_min'], svm_c=values['svm.C'],
                     svm_trim=values['svm.trim'], svm_weight=values['svm.weight'])


def load_stage(values: dict[str, Any]) -> MSMStage:
    """The MSM stage for resolved parameters; raises ValueError with the reason."""
    from dmdsm_msm.model_io import load_model

    if not values['model']:
        raise ValueError('no model given (parameter model)')
    path = resolve_model(values['model'])
    try:
        model = load_model(path)
    except FileNotFoundError as exc:
        raise ValueError(f'model file {path} not found') from exc
    expected = [c.strip() for c in values['expected_classes'].split(',') if c.strip()]
    names = class_names_of(model)
    if expected and names != expected:
        raise ValueError(f'model {path} has classes {names}, expected {expected}')
    return MSMStage(model, mbs_config(values))
