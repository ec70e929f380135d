"""The MSM figure (paper Fig. 1 / 8 / 9): scan points, contour, 95 % band, labels, boundaries.

Single-trajectory scans (and several trajectories sharing one beam direction) are drawn in
the plane spanned by the scan direction and the beam, with the axis closer to the world z
axis vertical, in millimetres. Objects scanned along several beam directions (the coke
bottle's triple scan) are drawn as a 3-D view. Colours are per label with the class names in
the legend; detected medium boundaries are black dashed lines; where the bag has truth, the
true boundary (midway between consecutive scan points whose true class differs) is a
yellow line. The figure is drawn from a :class:`~dmdsm_bringup.pipeline.PipelineResult`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dmdsm_common.pointcloud import xyz

COLOURS = ('#1f77b4', '#d62728', '#2ca02c', '#9467bd', '#ff7f0e', '#8c564b', '#e377c2',
           '#17becf', '#bcbd22', '#7f7f7f')


def _plane_axes(x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(horizontal, vertical) unit axes of the plot plane for points x and mean beam v."""
    centred = x - x.mean(axis=0)
    u = np.linalg.svd(centred, full_matrices=False)[2][0] if len(x) > 1 else np.array([1, 0, 0.])
    v = v / np.linalg.norm(v)
    u = u - (u @ v) * v
    u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-9 else np.cross(v, [0, 0, 1.0])
    if abs(u[2]) > abs(v[2]):
        horiz, vert = -v, u
    else:
        horiz, vert = u, -v
    if vert[2] < 0:
        vert = -vert
    if horiz[np.argmax(np.abs(horiz))] < 0:
        horiz = -horiz
    return horiz, vert


def _true_boundaries(result: Any, x: np.ndarray, seqs: np.ndarray) -> np.ndarray:
    """Midpoints (k, 3) between consecutive scan points (same trajectory) of different true
    class."""
    if result.truth is None:
        return np.zeros((0, 3))
    by_seq = {int(s) & 0xFFFFFFFF: n for s, n in zip(result.truth.seq, result.truth.label_name)}
    names = [by_seq.get(int(s), '') for s in seqs]
    scan = result.fused_rows['scan_id'][np.argsort(result.fused_rows['seq'], kind='stable')]
    mids = [0.5 * (x[i] + x[i + 1]) for i in range(len(x) - 1)
            if names[i] != names[i + 1] and scan[i] == scan[i + 1]]
    return np.array(mids).reshape(-1, 3)


def plot_result(result: Any, path: Path, title: str | None = None) -> None:
    """Write the MSM figure of ``result`` to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fused = result.fused_rows
    order = np.argsort(fused['seq'], kind='stable')
    fused = fused[order]
    x = xyz(fused)
    contour = result.contour
    class_names = result.msm.class_names if result.msm is not None else []
    map_rows = result.map.rows if result.map is not None else None
    beams = np.stack([fused['vx'], fused['vy'], fused['vz']], axis=-1).astype(float)
    multi_beam = len(beams) > 1 and np.max(np.linalg.norm(beams - beams.mean(0), axis=1)) > 0.3
    title = title or (result.scene.name if result.scene is not None else 'MSM')
    path.parent.mkdir(parents=True, exist_ok=True)
    if multi_beam:
        _plot_3d(plt, result, x, contour, map_rows, class_names, path, title)
        return
    horiz, vert = _plane_axes(x, beams.mean(axis=0) if len(beams) else np.array([0, 0, -1.]))
    to2d = lambda p: np.stack([p @ horiz, p @ vert], axis=-1) * 1e3  # noqa: E731 [mm]

    fig, (ax, axd) = plt.subplots(1, 2, figsize=(10.0, 6.5), dpi=120,
                                  gridspec_kw={'width_ratios': [1.2, 1.0]})
    _plot_deviation(axd, result, x, contour, map_rows, class_names, to2d, horiz, vert)
    if contour is not None and contour.size:
        c = contour[np.lexsort((contour['seq'], contour['scan_id']))]
        cx = xyz(c)
        n = np.stack([c['nx'], c['ny'], c['nz']], axis=-1).astype(float)
        band = np.asarray(c['band'], float)[:, None]
        ok = np.all(np.isfinite(n), axis=1) & np.isfinite(band[:, 0])
        if ok.any():
            lo, hi = to2d(cx[ok] - band[ok] * n[ok]), to2d(cx[ok] + band[ok] * n[ok])
            ax.fill(np.r_[lo[:, 0], hi[::-1, 0]], np.r_[lo[:, 1], hi[::-1, 1]],
                    color='orange', alpha=0.35, lw=0, label='95 % band')
        labels = _contour_labels(c, map_rows)
        p2 = to2d(cx)
        if labels is None:
            ax.plot(p2[:, 0], p2[:, 1], '-', color='green', lw=1.5, label='contour')
        else:
            for h in np.unique(labels):
                sel = labels == h
                name = class_names[h] if h < len(class_names) else str(h)
                ax.plot(p2[sel, 0], p2[sel, 1], '.', ms=5, color=COLOURS[h % len(COLOURS)],
                        label=name)
    p2 = to2d(x)
    ax.plot(p2[:, 0], p2[:, 1], 'k.', ms=6, label='scan points')
    if result.map is not None:
        span = np.ptp(p2, axis=0).max() if len(p2) > 1 else 10.0
        centre = p2.mean(axis=0) if len(p2) else np.zeros(2)
        for i, plane in enumerate(result.map.hyperplanes):
            seg = _plane_line(np.asarray(plane.k, float), float(plane.b), horiz, vert,
                              centre / 1e3, span / 1e3)
            if seg is not None:
                ax.plot(seg[:, 0] * 1e3, seg[:, 1] * 1e3, 'k--', lw=1.2,
                        label='detected boundary' if i == 0 else None)
    truth_mid = _true_boundaries(result, x, fused['seq'])
    for i, m in enumerate(truth_mid):
        q = to2d(m[None, :])[0]
        ax.axhline(q[1], color='gold', lw=2, alpha=0.8,
                   label='true boundary' if i == 0 else None) if abs(vert[2]) > 0.7 else \
            ax.axvline(q[0], color='gold', lw=2, alpha=0.8,
                       label='true boundary' if i == 0 else None)
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('mm')
    ax.set_ylabel('mm')
    ax.set_title(f'{title}: material / structure map')
    ax.legend(loc='best', fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_deviation(ax: Any, result: Any, x: np.ndarray, contour: np.ndarray | None,
                    map_rows: np.ndarray | None, class_names: list[str], to2d: Any,
                    horiz: np.ndarray, vert: np.ndarray) -> None:
    """Right panel: the contour's depth about its median [mm] against the scan coordinate,
    magnified so the 95 % band and the point errors are visible."""
    p2 = to2d(x)
    if not len(p2):
        return
    along = 1 if abs(vert[2]) > 0.7 else 0   # the scan coordinate: vertical if upright
    depth = 1 - along
    ref = float(np.median(p2[:, depth]))
    if contour is not None and contour.size:
        c = contour[np.lexsort((contour['seq'], contour['scan_id']))]
        cx = xyz(c)
        c2 = to2d(cx)
        n = np.stack([c['nx'], c['ny'], c['nz']], axis=-1).astype(float)
        band = np.asarray(c['band'], float)
        ok = np.all(np.isfinite(n), axis=1) & np.isfinite(band)
        # the band [m] lies along the normal; its extent along the depth axis [mm]:
        half = np.abs(n @ (horiz, vert)[depth]) * band * 1e3
        order = np.argsort(c2[:, along])
        sel = order[ok[order]]
        lo, hi = c2[sel, depth] - ref - half[sel], c2[sel, depth] - ref + half[sel]
        if along == 1:
            ax.fill_betweenx(c2[sel, along], lo, hi, color='orange', alpha=0.35, lw=0,
                             label='95 % band')
        else:
            ax.fill_between(c2[sel, along], lo, hi, color='orange', alpha=0.35, lw=0,
                            label='95 % band')
        labels = _contour_labels(c, map_rows)
        for h in (np.unique(labels) if labels is not None else [None]):
            m = np.ones(len(c), bool) if h is None else labels == h
            m = m[order]
            idx = order[m]
            colour = 'green' if h is None else COLOURS[int(h) % len(COLOURS)]
            name = 'contour' if h is None else (class_names[h] if h < len(class_names)
                                                else str(h))
            pts = (c2[idx, depth] - ref, c2[idx, along])
            ax.plot(*(pts if along == 1 else pts[::-1]), '.', ms=4, color=colour, label=name)
    pts = (p2[:, depth] - ref, p2[:, along])
    ax.plot(*(pts if along == 1 else pts[::-1]), 'k.', ms=6, label='scan points')
    if result.scene is not None:
        err = result.scene.distance_to_surface(x) * 1e3
        ax.set_title(f'depth about {ref:.2f} mm (magnified); |error| '
                     f'{err.mean():.3f} +- {err.std():.3f} mm', fontsize=9)
    ax.set_xlabel('mm' if along == 1 else 'mm (scan)')
    ax.grid(alpha=0.3)
    ax.legend(loc='best', fontsize=7)


def _contour_labels(contour: np.ndarray, map_rows: np.ndarray | None) -> np.ndarray | None:
    """Label of each contour row from the map (matched by position)."""
    if map_rows is None or not map_rows.size:
        return None
    from scipy.spatial import cKDTree

    _, idx = cKDTree(xyz(map_rows)).query(xyz(contour))
    return map_rows['label'][idx].astype(int)


def _plane_line(k: np.ndarray, b: float, horiz: np.ndarray, vert: np.ndarray,
                centre2: np.ndarray, span: float) -> np.ndarray | None:
    """Intersection of k.x = b with the plot plane as a 2-D segment [m] (None if parallel)."""
    a = np.array([k @ horiz, k @ vert])
    if np.linalg.norm(a) < 1e-9:
        return None
    a_n = a / np.linalg.norm(a)
    off = b / np.linalg.norm(a)
    foot = centre2 - (centre2 @ a_n - off) * a_n
    d = np.array([-a_n[1], a_n[0]])
    return np.array([foot - span * d, foot + span * d])


def _plot_3d(plt: Any, result: Any, x: np.ndarray, contour: np.ndarray | None,
             map_rows: np.ndarray | None, class_names: list[str], path: Path,
             title: str) -> None:
    fig = plt.figure(figsize=(7.0, 6.5), dpi=120)
    ax = fig.add_subplot(projection='3d')
    if contour is not None and contour.size:
        cx = xyz(contour) * 1e3
        labels = _contour_labels(contour, map_rows)
        interp = contour['modality'] == 0
        if labels is None:
            ax.scatter(*cx[interp].T, s=3, c='green', label='interpolated')
        else:
            for h in np.unique(labels):
                sel = interp & (labels == h)
                name = class_names[h] if h < len(class_names) else str(h)
                ax.scatter(*cx[sel].T, s=3, color=COLOURS[h % len(COLOURS)], label=name)
    if map_rows is not None and map_rows.size:
        scan = map_rows[map_rows['modality'] > 0]
        for h in np.unique(scan['label']):
            sel = scan['label'] == h
            ax.scatter(*(xyz(scan[sel]) * 1e3).T, s=14, edgecolor='k',
                       color=COLOURS[int(h) % len(COLOURS)])
    else:
        ax.scatter(*(x * 1e3).T, s=14, c='k', label='scan points')
    truth_mid = _true_boundaries(result, x, np.sort(result.fused_rows['seq']))
    if len(truth_mid):
        ax.scatter(*(truth_mid * 1e3).T, s=40, c='gold', marker='_', label='true boundary')
    ax.set_xlabel('x [mm]')
    ax.set_ylabel('y [mm]')
    ax.set_zlabel('z [mm]')
    ax.set_title(title)
    ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
