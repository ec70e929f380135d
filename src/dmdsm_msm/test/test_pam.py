"""PAM (BUILD + SWAP) against brute force on small sets."""

import itertools

import numpy as np
import pytest

from dmdsm_msm.pam import pam, total_cost


def _brute(D, k):
    return min(total_cost(D, np.array(c)) for c in itertools.combinations(range(len(D)), k))


def _no_improving_swap(D, med):
    c0 = total_cost(D, med)
    for i in range(len(med)):
        for j in range(len(D)):
            if j in med:
                continue
            m2 = med.copy()
            m2[i] = j
            if total_cost(D, m2) < c0 - 1e-12:
                return False
    return True


def test_clustered_sets_reach_global_optimum():
    rng = np.random.default_rng(0)
    for _ in range(10):
        k = rng.integers(2, 4)
        centres = rng.random((k, 2)) * 10
        X = np.concatenate([c + 0.3 * rng.standard_normal((3, 2)) for c in centres])
        D = np.linalg.norm(X[:, None] - X[None], axis=-1)
        r = pam(D, k)
        assert r.cost == pytest.approx(_brute(D, k))


def test_random_asymmetric_local_optimum_and_mostly_global():
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(40):
        n, k = int(rng.integers(5, 10)), int(rng.integers(1, 4))
        D = rng.random((n, n))
        np.fill_diagonal(D, 0.0)
        r = pam(D, k)
        best = _brute(D, k)
        assert r.cost >= best - 1e-12
        assert _no_improving_swap(D, r.medoids)
        assert r.cost == pytest.approx(total_cost(D, r.medoids))
        hits += abs(r.cost - best) < 1e-12
    # PAM is a local search, not an exhaustive one: the optimum in at least 85 % of these
    # cases (39 of 40 with this generator and seed)
    assert hits >= 34


def test_asymmetric_convention_point_to_medoid():
    # D[i, m]: cost of point i served by medoid m.  Point 1 is cheap to serve everything
    # from (column 1 small) but expensive to be served (row 1 large).
    D = np.array([[0.0, 1.0, 5.0],
                  [9.0, 0.0, 9.0],
                  [5.0, 1.0, 0.0]])
    r = pam(D, 1)
    assert list(r.medoids) == [1] and r.cost == pytest.approx(2.0)


def test_deterministic_and_edge_cases():
    rng = np.random.default_rng(2)
    X = rng.random((30, 3))
    D = np.linalg.norm(X[:, None] - X[None], axis=-1)
    a, b = pam(D, 4), pam(D.copy(), 4)
    np.testing.assert_array_equal(a.medoids, b.medoids)
    np.testing.assert_array_equal(a.labels, b.labels)
    allm = pam(D[:3, :3], 5)  # fewer points than k: every point its own medoid
    assert list(allm.medoids) == [0, 1, 2] and allm.cost == 0.0
    one = pam(D, 1)
    assert np.all(one.labels == 0)
    ties = pam(np.zeros((4, 4)), 2)
    assert list(ties.medoids) == [0, 1]
    with pytest.raises(ValueError):
        pam(np.ones((2, 3)), 1)
    f32 = pam(D.astype(np.float32), 4)
    np.testing.assert_array_equal(f32.medoids, a.medoids)


def test_clara_matches_pam_on_clustered_data():
    from dmdsm_msm.pam import clara

    rng = np.random.default_rng(5)
    centres = rng.random((4, 3))
    X = np.concatenate([c + 0.02 * rng.standard_normal((300, 3)) for c in centres])
    D = np.linalg.norm(X[:, None] - X[None], axis=-1)
    full = pam(D, 4)
    calls = []

    def block(r, c):
        calls.append(r.size * c.size)
        return D[np.ix_(r, c)]

    cl = clara(block, len(X), 4, seed=0)
    assert cl.cost <= full.cost * 1.02
    assert max(calls) < D.size  # never asked for the full matrix
    np.testing.assert_array_equal(cl.labels, np.argmin(D[:, cl.medoids], axis=1))
