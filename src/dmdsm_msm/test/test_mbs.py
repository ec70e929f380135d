"""MBS eq. (9)-(13): KL, cost, BCCs, SVM boundaries, eq. 13 assignment, ablations, edges."""


import numpy as np
import pytest

from dmdsm_msm.mbs import (
    Hyperplane,
    MBSConfig,
    assign_labels,
    cost_matrix,
    find_bccs,
    fit_boundaries,
    kl_matrix,
    msm_labels,
    restore_mask,
    svm_weights,
)


def _line(n=60, flip=(), z_split=0.05, seed=0, conf=0.8):
    """Scan points on a vertical line (x = 30 mm), class 1 above z_split; flipped labels."""
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, 0.1, n)
    x = np.c_[np.full(n, 0.03) + rng.normal(0, 2e-5, n), np.zeros(n), z]
    truth = (z > z_split).astype(int)
    pred = truth.copy()
    pred[list(flip)] = 1 - pred[list(flip)]
    A = np.full((n, 2), 1 - conf)
    A[np.arange(n), pred] = conf
    return x, A, truth


def test_kl_by_hand_and_direction():
    P = np.array([[0.5, 0.5]])
    Q = np.array([[0.9, 0.1]])
    kl_pq = 0.5 * np.log(0.5 / 0.9) + 0.5 * np.log(0.5 / 0.1)
    kl_qp = 0.9 * np.log(0.9 / 0.5) + 0.1 * np.log(0.1 / 0.5)
    assert kl_matrix(P, Q)[0, 0] == pytest.approx(kl_pq)
    assert kl_matrix(Q, P)[0, 0] == pytest.approx(kl_qp)
    assert kl_pq != pytest.approx(kl_qp)
    K = kl_matrix(np.vstack([P, Q]))
    assert K[0, 1] == pytest.approx(kl_pq) and K[1, 0] == pytest.approx(kl_qp)


def test_kl_zero_probability_is_finite():
    P = np.array([[1.0, 0.0], [0.0, 1.0]])
    K = kl_matrix(P)
    assert np.all(np.isfinite(K)) and K[0, 1] > 10  # floored at 1e-6: ~ln(1e6)


def test_cost_matrix_eq9():
    x = np.array([[0.0, 0, 0], [0.003, 0.004, 0]])  # 5 mm apart
    A = np.array([[0.5, 0.5], [0.9, 0.1]])
    C = cost_matrix(x, A, lam=2.0, dist_scale=0.005)
    assert C[0, 1] == pytest.approx(1.0 + 2.0 * kl_matrix(A)[0, 1])
    assert C[1, 0] == pytest.approx(1.0 + 2.0 * kl_matrix(A)[1, 0])
    assert C[0, 0] == 0.0


def test_bcc_definition():
    # two tight groups; the second mixes labels -> exactly its members are the BCC
    x = np.r_[np.zeros((4, 3)), np.full((4, 3), 0.05)]
    labels = np.array([0, 0, 0, 0, 1, 1, 0, 1])
    A = np.eye(2)[labels] * 0.98 + 0.01
    C = cost_matrix(x, A, lam=0.0, dist_scale=0.005)  # position only
    clusters, initial, final = find_bccs(C, labels, k_c=2, k_s=0)
    np.testing.assert_array_equal(initial, [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(final, initial)  # k_s = 0: all initial BCC members
    _, _, final2 = find_bccs(C, labels, k_c=2, k_s=3)
    assert final2.sum() <= initial.sum()
    assert not final2[:4].any()


def test_svm_hyperplane_separates_toy_set():
    rng = np.random.default_rng(0)
    x = np.r_[rng.normal([0, 0, 0.0], 0.002, (20, 3)), rng.normal([0, 0, 0.02], 0.002, (20, 3))]
    lab = np.r_[np.zeros(20, int), np.ones(20, int)]
    (hp,) = fit_boundaries(x, lab)
    assert np.linalg.norm(hp.k) == pytest.approx(1.0)
    assert {hp.c1, hp.c2} == {0, 1}
    side = hp.side(x) >= 0
    np.testing.assert_array_equal(np.where(side, hp.c1, hp.c2), lab)
    assert abs(hp.k[2]) > 0.9 and 0.005 < hp.b / hp.k[2] < 0.015


def _outlier_line():
    """20 points 1 mm apart on z (x = 30 mm): class 1 for z <= 9 mm, 0 above, and one
    wrong label at z = 0, 9.5 mm from the true boundary (9.5 mm, midway between 9 and 10)."""
    z = np.arange(20) * 1e-3
    x = np.c_[np.full(20, 0.03), np.zeros(20), z]
    lab = (z <= 0.0090001).astype(int)
    lab[0] = 0
    return x, lab


def _boundary_z(hp):
    return hp.b / hp.k[2]  # k is (0, 0, +-1) on a vertical line: b / k_z is the crossing [m]


def test_trimmed_svm_ignores_a_far_wrong_label():
    x, lab = _outlier_line()
    (plain,) = fit_boundaries(x, lab, C=1000.0, trim=0)
    (trimmed,) = fit_boundaries(x, lab, C=1000.0, trim=3)
    # the soft margin is dragged towards the wrong label at z = 0 ...
    assert _boundary_z(plain) < 0.0090
    # ... the refit without it is the hard-margin boundary of eq. 12 on the other 19 points
    assert _boundary_z(trimmed) == pytest.approx(0.0095, abs=1e-4)
    got = assign_labels(x, x, lab, [trimmed])
    np.testing.assert_array_equal(got, (x[:, 2] <= 0.0090001).astype(int))


def test_trim_stops_before_a_class_vanishes():
    # the only point of class 1 sits among class 0: a plane may misclassify it, but trimming
    # must not remove the last point of a class (the refit would have one class)
    z = np.arange(11) * 1e-3
    x = np.c_[np.zeros(11), np.zeros(11), z]
    lab = np.zeros(11, int)
    lab[5] = 1
    planes = fit_boundaries(x, lab, C=1.0, trim=5)
    assert len(planes) == 1 and {planes[0].c1, planes[0].c2} == {0, 1}


def test_separable_labels_unchanged_by_trimming():
    x, lab = _outlier_line()
    lab[0] = 1  # now separable
    (a,) = fit_boundaries(x, lab, C=1000.0, trim=0)
    (b,) = fit_boundaries(x, lab, C=1000.0, trim=3)
    assert _boundary_z(a) == pytest.approx(_boundary_z(b), abs=1e-12)


def test_eq13_assignment_and_boundary_convention():
    x = np.array([[0, 0, 0.0], [0, 0, 0.01]])
    lab = np.array([0, 1])
    hp = Hyperplane(k=np.array([0, 0, 1.0]), b=0.005, c1=1, c2=0)
    pts = np.array([[0, 0, 0.004], [0, 0, 0.005], [0, 0, 0.0051], [0.001, 0, 0.02]])
    # exactly on the hyperplane -> c1 (k.x >= b)
    np.testing.assert_array_equal(assign_labels(pts, x, lab, [hp]), [0, 1, 1, 1])
    np.testing.assert_array_equal(assign_labels(pts, x, lab, []), [0, 0, 1, 1])


def test_three_classes_pairwise_planes_and_assignment():
    z = np.linspace(0, 0.09, 46)
    x = np.c_[np.zeros_like(z), np.zeros_like(z), z]
    lab = np.digitize(z, [0.03, 0.06])  # 0 | 1 | 2 along z
    planes = fit_boundaries(x, lab)
    assert sorted((min(p.c1, p.c2), max(p.c1, p.c2)) for p in planes) == [(0, 1), (1, 2)]
    q = np.array([[0.001, 0, 0.01], [0.001, 0, 0.045], [0.001, 0, 0.08]])
    np.testing.assert_array_equal(assign_labels(q, x, lab, planes), [0, 1, 2])


def test_full_pipeline_fixes_noise_and_ablations():
    x, A, truth = _line(flip=(5, 12, 40, 51))
    init = (np.argmax(A, axis=1) == truth).mean()
    res = {}
    for name, lnf_on, mbs_on in (('lnf', True, False), ('mbs', False, True),
                                 ('both', True, True)):
        r = msm_labels(x, A, config=MBSConfig(use_lnf=lnf_on, use_mbs=mbs_on))
        res[name] = (r.labels == truth).mean()
        np.testing.assert_allclose(r.probabilities.sum(axis=1), 1.0)
    assert init < 0.95
    assert res['both'] >= 0.98 and res['both'] >= max(res['lnf'], res['mbs']) - 1e-12
    r = msm_labels(x, A, x_extra=np.array([[0.031, 0, 0.02], [0.031, 0, 0.09]]))
    np.testing.assert_array_equal(r.labels_extra, [0, 1])
    assert r.bcc_member.shape == (60,) and r.clusters.max() < MBSConfig().k_c


def test_lnf_rule_and_beta_reach_the_filter():
    """MBSConfig's LNF rule and beta are the ones applied (MBS off: A_hat is LNF's output)."""
    from dmdsm_msm.lnf import lnf

    x, A, _ = _line(n=30, flip=(7, 20), conf=0.7)
    A = A + np.random.default_rng(3).uniform(0, 0.05, A.shape)
    A /= A.sum(axis=1, keepdims=True)
    got = {}
    for rule, beta in (('average', 1.0), ('product', 1.0), ('product', 2.5)):
        r = msm_labels(x, A, config=MBSConfig(use_mbs=False, lnf_rule=rule, lnf_beta=beta))
        np.testing.assert_array_equal(r.probabilities, lnf(x, A, MBSConfig().lnf_n, None, rule,
                                                           beta))
        got[rule, beta] = r.probabilities
    assert not np.allclose(got['average', 1.0], got['product', 1.0])
    assert not np.allclose(got['product', 1.0], got['product', 2.5])
    assert MBSConfig().lnf_rule == 'product'


def test_bcc_restore_uses_unfiltered():
    x, A, _ = _line(n=30, flip=(14, 15))
    cfg = MBSConfig(k_s=0)
    r = msm_labels(x, A, config=cfg)
    np.testing.assert_allclose(r.probabilities[r.bcc_member], A[r.bcc_member])
    assert r.bcc_member.any() and not r.bcc_member.all()


def test_edge_cases():
    # one class only
    x, A, _ = _line(n=20)
    A1 = np.ones((20, 1))
    r = msm_labels(x, A1, x_extra=np.zeros((3, 3)))
    assert np.all(r.labels == 0) and r.hyperplanes == [] and np.all(r.labels_extra == 0)
    # all points in one cluster
    x, A, truth = _line(n=20)
    r = msm_labels(x, A, config=MBSConfig(k_c=1))
    assert np.all(r.clusters == 0) and r.bcc_initial.all()
    assert (r.labels == truth).mean() >= 0.95
    # fewer points than k_c
    r = msm_labels(x[:3], A[:3], config=MBSConfig(k_c=10))
    assert r.labels.shape == (3,)
    # single point, empty input
    assert msm_labels(x[:1], A[:1]).labels.shape == (1,)
    assert msm_labels(np.zeros((0, 3)), np.zeros((0, 2))).labels.shape == (0,)
    # zero-probability classes (H = 8, six classes never predicted)
    A8 = np.zeros((20, 8))
    A8[:10, 2] = 1.0
    A8[10:, 5] = 1.0
    r = msm_labels(x, A8)
    assert set(np.unique(r.labels)) <= {2, 5} and np.all(np.isfinite(r.probabilities))
    with pytest.raises(ValueError):
        msm_labels(x, A[:5])


def test_eight_classes_blocks():
    n = 98
    y = np.linspace(-0.0395, 0.0395, n)
    x = np.c_[np.full(n, 0.01), y, np.full(n, 0.01)]
    truth = np.clip(((y + 0.04) / 0.01).astype(int), 0, 7)
    rng = np.random.default_rng(4)
    pred = truth.copy()
    noisy = rng.choice(n, 6, replace=False)
    pred[noisy] = rng.integers(0, 8, 6)
    A = np.full((n, 8), 0.2 / 7)
    A[np.arange(n), pred] = 0.8
    r = msm_labels(x, A)
    assert (r.labels == truth).mean() >= 0.95
    assert len(r.hyperplanes) >= 7


def test_moderate_map_uses_the_sampled_pam_path():
    # 1000 points take the CLARA path of find_bccs (timing is for bench/); the result must
    # still label the clean runs between the flipped points correctly.
    x, A, truth = _line(n=1000, flip=range(0, 1000, 37))
    r = msm_labels(x, A)
    assert r.labels.shape == (1000,)
    assert (r.labels == truth).mean() >= 0.95


def test_svm_weights_by_hand():
    A = np.array([[0.7, 0.2, 0.1], [0.4, 0.4, 0.2], [0.1, 0.3, 0.6]])
    np.testing.assert_allclose(svm_weights(A), [0.5, 1e-3, 0.3])  # a tie keeps the floor
    assert svm_weights(A, 'none') is None
    assert svm_weights(np.ones((4, 1))) is None                    # one class: nothing to weigh
    with pytest.raises(ValueError, match='margin'):
        svm_weights(A, 'confidence')


def _boundary_neighbour(conf_wrong):
    """21 points on a line (x jitter 20 um), class 1 above z = 10.5 mm; the last class-0
    point (z = 9 mm) labelled 1 with confidence conf_wrong."""
    rng = np.random.default_rng(1)
    z = np.linspace(0.0, 0.02, 21)
    x = np.c_[0.03 + rng.normal(0, 2e-5, 21), np.zeros(21), z]
    truth = (z > 0.0105).astype(int)
    lab = truth.copy()
    lab[9] = 1
    A = np.where(lab[:, None] == np.arange(2), 0.85, 0.15)
    A[9] = [1 - conf_wrong, conf_wrong]
    return x, lab, A, truth


def test_weighted_svm_does_not_follow_an_unsure_label_at_the_boundary():
    x, lab, A, truth = _boundary_neighbour(0.55)
    plain = fit_boundaries(x, lab, 1000.0, trim=3)[0]
    weighted = fit_boundaries(x, lab, 1000.0, trim=3, weight=svm_weights(A))[0]
    # unweighted, the (separable) wrong label pulls the boundary below z = 9 mm (+ margin)
    assert plain.b < 0.0095
    assert np.sum((plain.side(x) >= 0) != truth) == 1
    # weighted by the 0.1 margin it is outvoted: the boundary stays between 10 and 11 mm
    assert 0.010 < weighted.b < 0.011
    np.testing.assert_array_equal((weighted.side(x) >= 0).astype(int), truth)
    # a sure label at the same place is followed as before: the weight is what decides
    x, lab, A, _ = _boundary_neighbour(0.85)
    assert fit_boundaries(x, lab, 1000.0, trim=3, weight=svm_weights(A))[0].b < 0.0095


def test_restore_only_members_sure_of_themselves():
    x, A, _ = _line(n=30, flip=(14, 15))
    A[15] = [0.45, 0.55]                        # a weak (wrong) member of the boundary cluster
    paper = msm_labels(x, A, config=MBSConfig(k_s=0, restore_min=0.0))
    gated = msm_labels(x, A, config=MBSConfig(k_s=0))
    assert paper.bcc_member[15] and gated.bcc_member[15]
    np.testing.assert_array_equal(paper.restored, paper.bcc_member)
    np.testing.assert_array_equal(gated.restored, paper.bcc_member & (A.max(axis=1) >= 0.8))
    assert not gated.restored[15] and gated.restored.any()
    np.testing.assert_allclose(gated.probabilities[gated.restored], A[gated.restored])
    lnf_only = msm_labels(x, A, config=MBSConfig(use_mbs=False))
    np.testing.assert_allclose(gated.probabilities[15], lnf_only.probabilities[15])
    np.testing.assert_array_equal(restore_mask(A, paper.bcc_member, 0.5), paper.bcc_member)
