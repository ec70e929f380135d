"""Parameters of the MSM stage: one table for ``msm_node`` and ``dmdsm process``."""

from __future__ import annotations

from dmdsm_common.params import ParamSpec
from dmdsm_msm.lnf import DEFAULT_BETA, DEFAULT_N, DEFAULT_RULE, DEFAULT_SCALE, MAX_BETA, RULES
from dmdsm_msm.mbs import MBSConfig

_D = MBSConfig()

TABLE: dict[str, ParamSpec] = {
    'model': ParamSpec('', 'classifier model file (.model.npz) or shipped model name; empty: '
                       'the shipped model whose classes equal expected_classes',
                       read_only=True),
    'expected_classes': ParamSpec('', 'comma-separated class names the model must have, in '
                                  'order (empty: accept the model as it is)', read_only=True),
    'lnf.enable': ParamSpec(True, 'local noise filtering (eq. 7-8)'),
    'lnf.n': ParamSpec(DEFAULT_N, 'LNF nearest neighbours n', 1, 1000),
    'lnf.scale': ParamSpec(float(DEFAULT_SCALE or 0.0), 'LNF distance scale s of the sigmoid '
                           'weight 1/(1+exp(d/s)) [m]; 0 = the median nearest-neighbour '
                           'spacing of the scan points', 0.0, 1.0),
    'lnf.rule': ParamSpec(DEFAULT_RULE, "how a point's distribution is combined with its "
                          "neighbours': product = its own a_i times the neighbours' weighted "
                          'mean to the power lnf.beta (chosen on the training scenes), '
                          'average = the weighted mean with itself (eq. 8 as printed)',
                          choices=RULES),
    'lnf.beta': ParamSpec(DEFAULT_BETA, "exponent of the neighbours' prior in the product rule "
                          '(0 = no filtering)', 0.0, MAX_BETA),
    'mbs.enable': ParamSpec(True, 'medium boundary search (PAM clustering, BCC split, LNF undo)'),
    'mbs.k_c': ParamSpec(_D.k_c, 'initial PAM clusters k_c', 1, 1000),
    'mbs.k_s': ParamSpec(_D.k_s, 'bisecting PAM stages per boundary-crossing cluster k_s', 0,
                         20),
    'mbs.lambda': ParamSpec(float(_D.lam), 'weight lambda of the KL term of eq. 9', 0.0, 1e6),
    'mbs.dist_scale': ParamSpec(float(_D.dist_scale), 'distance normalisation of eq. 9 [m]',
                                1e-6, 10.0),
    'mbs.restore_min': ParamSpec(float(_D.restore_min), 'LNF is undone for a member of a '
                                 'remaining boundary-crossing cluster only when its own '
                                 'top class probability is at least this (0 = every member, '
                                 'as in the paper)', 0.0, 1.0),
    'svm.C': ParamSpec(float(_D.svm_c), 'soft-margin penalty of the boundary SVM', 1e-6, 1e6),
    'svm.trim': ParamSpec(_D.svm_trim, 'boundary SVM refits without the scan points the '
                          'previous hyperplane misclassifies (0 = one soft-margin fit)', 0, 20),
    'svm.weight': ParamSpec(_D.svm_weight, 'slack weight of each scan point in the boundary '
                            'SVM: margin = gap between its two largest class probabilities, '
                            'none = every point 1 (eq. 12 as printed)',
                            choices=('margin', 'none')),
}
