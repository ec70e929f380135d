"""Parameters of the fusion stage and the contour: one table for ``fusion_node`` and
``dmdsm process``."""

from __future__ import annotations

from typing import Any

from dmdsm_common.params import ParamSpec
from dmdsm_fusion.contour import ContourConfig

TABLE: dict[str, ParamSpec] = {
    'gate_chi2': ParamSpec(16.266, 'OA/US consistency gate (chi^2, 3 dof; 16.266 = 99.9 %): '
                           'an inconsistent pair becomes the moment-matched mixture of its two '
                           'points instead of their MLE; 0 disables', 0.0, 1e6),
    'shared_pose': ParamSpec(True, 'fuse with the OA/US cross-covariance of the shared sensor '
                             'pose (honest covariance); false: the paper\'s eq. 5-6 as printed'),
    'contour.per_gap': ParamSpec(3, 'interpolated points between consecutive scan points of '
                                 'one trajectory', 0, 100),
    'contour.per_gap_across': ParamSpec(3, 'interpolated points between neighbouring '
                                        'trajectories (multi-scan objects)', 0, 100),
    'contour.across': ParamSpec(True, 'interpolate across trajectories'),
    'contour.max_gap': ParamSpec(0.02, 'longest gap that is bridged by interpolation [m]',
                                 0.0, 1.0),
    'contour.offset': ParamSpec(1.0e-3, 'distance of the off-surface GP training points along '
                                'the beam [m]', 1e-5, 0.05),
    'contour.radius': ParamSpec(0.0, 'thin-plate kernel R [m]; 0 = radius_factor x the largest '
                                'pairwise distance', 0.0, 10.0),
    'contour.radius_factor': ParamSpec(2.0, 'R as a multiple of the largest pairwise distance',
                                       1.0, 10.0),
    'contour.nugget': ParamSpec(1e-8, 'GP nugget relative to R^3 (numerical stability)',
                                0.0, 1e-2),
    'contour.max_exact': ParamSpec(600, 'largest training set (3 per scan point) solved '
                                   'exactly; beyond it local GPs over nearest neighbours', 10,
                                   20000),
    'contour.local_k': ParamSpec(48, 'neighbours of a local GP', 4, 1000),
}


def contour_config(values: dict[str, Any]) -> ContourConfig:
    """ContourConfig from resolved parameter values."""
    radius = values['contour.radius']
    return ContourConfig(
        per_gap=values['contour.per_gap'], per_gap_across=values['contour.per_gap_across'],
        across=values['contour.across'], max_gap=values['contour.max_gap'],
        offset=values['contour.offset'], radius=radius if radius > 0 else None,
        radius_factor=values['contour.radius_factor'], nugget=values['contour.nugget'],
        max_exact=values['contour.max_exact'], local_k=values['contour.local_k'])
