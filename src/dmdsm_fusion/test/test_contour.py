"""GP implicit-surface contour: kernel properties, circle/plane reproduction, scale, reset."""

import tracemalloc

import numpy as np
import pytest

from dmdsm_common.threads import PacedExecutor
from dmdsm_fusion.contour import (
    ContourConfig,
    ContourModel,
    GPImplicitSurface,
    thin_plate,
)


def test_thin_plate_kernel_properties():
    r_big = 0.1
    r = np.linspace(0, r_big, 1001)
    k = thin_plate(r, r_big)
    assert k[0] == pytest.approx(r_big ** 3)
    assert k[-1] == pytest.approx(0.0, abs=1e-18)
    assert np.all(np.diff(k) < 0)  # strictly decreasing on (0, R)
    dk = np.gradient(k, r)
    assert abs(dk[0]) < 1e-2 * r_big ** 2 and abs(dk[-1]) < 1e-2 * r_big ** 2  # flat ends
    assert np.min(dk) < -0.5 * r_big ** 2  # ... but not flat in between (k'(R/2) = -1.5 R^2)
    np.testing.assert_allclose(k, (r_big - r) ** 2 * (r_big + 2 * r), rtol=1e-12, atol=1e-18)
    # clipped beyond R
    assert thin_plate(np.array([2 * r_big]), r_big)[0] == pytest.approx(0.0, abs=1e-15)


def test_kernel_matrix_positive_definite_with_default_radius():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (300, 3))
    gp = GPImplicitSurface(x, np.zeros(300), 0.0, ContourConfig(nugget=0.0))
    assert gp.nugget_used == 0.0  # Cholesky succeeded without any nugget


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.02, 0.02, (40, 3))
    y = rng.normal(size=40) * 1e-3
    gp = GPImplicitSurface(x, y, 1e-10)
    q = rng.uniform(-0.01, 0.01, (5, 3))
    _, g, _ = gp.predict(q)
    h = 1e-7
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        num = (gp.predict(q + e)[0] - gp.predict(q - e)[0]) / (2 * h)
        np.testing.assert_allclose(g[:, d], num, rtol=1e-4, atol=1e-9)


def test_posterior_variance_small_at_data_large_away():
    x = np.array([[0.0, 0, 0], [0.01, 0, 0]])
    gp = GPImplicitSurface(x, np.zeros(2), 1e-12)
    _, _, v = gp.predict(np.array([[0.0, 0, 0], [0.005, 0.0, 0], [0.0, 0.02, 0.0]]))
    assert v[0] < 1e-9 < v[1] < v[2] <= gp.radius ** 3


def _local_gp(n=400, seed=2):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.02, 0.02, (n, 3))
    return GPImplicitSurface(x, rng.normal(size=n) * 1e-3, 1e-10,
                             ContourConfig(max_exact=10, local_k=24, chunk=64)), rng


def test_shared_fits_equal_own_fits_at_the_same_centre():
    gp, rng = _local_gp()
    q = rng.uniform(-0.01, 0.01, (150, 3))
    own = gp.predict(q)
    # every query fitted at itself, through centres/owner in shuffled order
    perm = rng.permutation(len(q))
    shared = gp.predict(q, centres=q[perm], owner=np.argsort(perm))
    for a, b in zip(own, shared):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-18)


def test_shared_fit_is_the_fit_of_its_centre():
    gp, rng = _local_gp()
    c = rng.uniform(-0.01, 0.01, (5, 3))
    q = c[[0, 0, 3, 4]] + rng.normal(scale=2e-4, size=(4, 3))
    m, g, v = gp.predict(q, centres=c, owner=np.array([0, 0, 3, 4]))
    for i, j in enumerate([0, 0, 3, 4]):  # the same as a GP over the centre's neighbours
        _, idx = gp._tree.query(c[j], k=gp.cfg.local_k)
        ref = GPImplicitSurface(gp.x[idx], gp.y[idx], gp._noise0[idx],
                                ContourConfig(radius=float(gp.cfg.radius_factor * np.max(
                                    np.linalg.norm(gp.x[idx][:, None] - gp.x[idx][None],
                                                   axis=-1)))))
        rm, rg, rv = ref.predict(q[i:i + 1])
        np.testing.assert_allclose([m[i], v[i]], [rm[0], rv[0]], rtol=1e-6, atol=1e-15)
        np.testing.assert_allclose(g[i], rg[0], rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match='owner'):
        gp.predict(q, centres=c, owner=np.array([0, 0, 3, 5]))
    with pytest.raises(ValueError, match='owner'):
        gp.predict(q, centres=c, owner=np.array([0, 1]))


@pytest.mark.parametrize('max_exact', [2000, 10])
def test_project_fixed_points_are_evaluated_in_place(max_exact):
    x, v = circle(30)
    tx = np.concatenate([x, x - 1e-3 * v, x + 1e-3 * v])
    ty = np.r_[np.zeros(30), np.full(30, 1e-3), np.full(30, -1e-3)]
    gp = GPImplicitSurface(tx, ty, 1e-12, ContourConfig(max_exact=max_exact))
    q = np.concatenate([x[:10], 1.02 * x[10:20]])  # 10 on the surface, 10 off it
    fixed = np.arange(20) < 10
    p, nrm, var, gn = gp.project(q, centres=x,
                                 owner=np.r_[np.arange(10), np.arange(10, 20)], fixed=fixed)
    np.testing.assert_array_equal(p[:10], x[:10])
    _, g_ref, v_ref = gp.predict(x[:10])  # same fits: the fixed points' own neighbourhoods
    np.testing.assert_allclose(nrm[:10] * gn[:10, None], g_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(var[:10], v_ref, rtol=1e-9, atol=1e-18)
    # the others moved onto the circle (0.6 mm off before)
    assert np.max(np.abs(np.linalg.norm(p[10:, :2], axis=1) - 0.03)) < 2e-5


def circle(n, radius=0.03, step_deg=10.0, z=0.0):
    a = np.deg2rad(np.arange(n) * step_deg)
    x = np.c_[radius * np.cos(a), radius * np.sin(a), np.full(n, z)]
    return x, -x / np.linalg.norm(x, axis=1, keepdims=True) * [1, 1, 0]


@pytest.mark.parametrize('max_exact', [2000, 10])  # exact and local paths
def test_circle_reproduced(max_exact):
    x, v = circle(30)
    cov = np.tile(1e-12 * np.eye(3), (30, 1, 1))
    m = ContourModel(ContourConfig(per_gap=3, max_exact=max_exact))
    m.add(x, cov, scan_id=0, seq=np.arange(30), direction=v)
    c = m.compute()
    q = c.positions[c.interpolated]
    assert len(q) == 29 * 3
    r = np.linalg.norm(q[:, :2], axis=1)
    chord_sag = 0.03 * (1 - np.cos(np.deg2rad(5)))  # 0.11 mm: linear interpolation error
    assert np.max(np.abs(r - 0.03)) < 0.1 * chord_sag  # worst at the open ends
    assert np.median(np.abs(r - 0.03)) < 0.03 * chord_sag
    assert np.max(np.abs(q[:, 2])) < 1e-9
    # normals point outwards (f > 0 outside)
    n_q = c.normal[c.interpolated]
    assert np.all(np.sum(n_q[:, :2] * q[:, :2], axis=1) / r > 0.99)


def test_plane_two_trajectories_across_and_covariances():
    xs = np.linspace(0, 0.01, 6)
    rows = [np.c_[xs, np.full(6, y), np.zeros(6)] for y in (0.0, 0.002)]
    v = np.tile([0.0, 0.0, -1.0], (6, 1))
    m = ContourModel(ContourConfig(per_gap=2, per_gap_across=1, across=True))
    covs = [np.tile(np.diag([1e-10, 2e-10, 3e-10]), (6, 1, 1)),
            np.tile(np.diag([4e-10, 4e-10, 4e-10]), (6, 1, 1))]
    for sid, (row, cv) in enumerate(zip(rows, covs)):
        m.add(row, cv, scan_id=sid, seq=np.arange(6) + 10 * sid, direction=v,
              modality=np.full(6, 3))
    c = m.compute()
    interp = c.interpolated
    assert interp.sum() == 2 * 5 * 2 + 6  # along both rows + one across per point of row 0
    np.testing.assert_allclose(c.positions[interp, 2], 0.0, atol=1e-9)
    across = interp & (np.abs(c.positions[:, 1] - 0.001) < 1e-9)
    assert across.sum() == 6
    # interpolated covariance: max(tr) / 3 * I of the neighbours
    np.testing.assert_allclose(c.cov[across], np.tile(12e-10 / 3 * np.eye(3), (6, 1, 1)))
    row0 = interp & (np.abs(c.positions[:, 1]) < 1e-6)
    np.testing.assert_allclose(c.cov[row0], np.tile(6e-10 / 3 * np.eye(3), (10, 1, 1)))
    assert set(c.modality[~interp]) == {3} and c.modality.dtype == np.uint8
    assert np.all(np.isfinite(c.band)) and np.all(c.band > 0)
    np.testing.assert_allclose(c.direction, np.tile([0.0, 0.0, -1.0], (len(c), 1)))
    np.testing.assert_allclose(c.sigma[~interp][:6], 6e-10)


def test_max_gap_and_reset():
    x = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.05, 0, 0]])
    m = ContourModel(ContourConfig(per_gap=4, max_gap=0.01))
    m.add(x, np.tile(1e-12 * np.eye(3), (3, 1, 1)), 0, np.arange(3),
          direction=np.tile([0, 0, -1.0], (3, 1)))
    assert m.compute().interpolated.sum() == 4  # the 49 mm gap is not bridged
    m.reset()
    assert len(m) == 0 and len(m.compute()) == 0


def test_nan_points_dropped_and_fallback_normals():
    x, _ = circle(20, step_deg=18)
    x[3] = np.nan
    m = ContourModel()
    m.add(x, np.tile(1e-12 * np.eye(3), (20, 1, 1)), 0, np.arange(20))  # no directions
    c = m.compute()
    assert (~c.interpolated).sum() == 19
    q = c.positions[c.interpolated]
    assert np.max(np.abs(np.linalg.norm(q[:, :2], axis=1) - 0.03)) < 0.2e-3


def test_thousands_of_points_local_path():
    # stacked-circle cylinder scan, 1500 points -> 4500 training points (local path)
    n_traj, per = 15, 100
    a = np.deg2rad(np.linspace(0, 350, per))
    pts, dirs, sid, seq = [], [], [], []
    for s in range(n_traj):
        z = 0.001 * s
        pts.append(np.c_[0.03 * np.cos(a), 0.03 * np.sin(a), np.full(per, z)])
        dirs.append(-np.c_[np.cos(a), np.sin(a), np.zeros(per)])
        sid.append(np.full(per, s))
        seq.append(s * per + np.arange(per))
    m = ContourModel(ContourConfig(per_gap=1, per_gap_across=1, max_gap=0.005))
    m.add(np.concatenate(pts), np.tile(1e-12 * np.eye(3), (n_traj * per, 1, 1)),
          np.concatenate(sid), np.concatenate(seq), direction=np.concatenate(dirs))
    tracemalloc.start()
    c = m.compute()  # its time is measured in bench/, not asserted here
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    q = c.positions[c.interpolated]
    assert len(q) == n_traj * (per - 1) + (n_traj - 1) * per
    assert np.percentile(np.abs(np.linalg.norm(q[:, :2], axis=1) - 0.03), 99) < 5e-6
    # an exact GP on 4500 training points would hold 4500^2 doubles (162 MB) per matrix
    assert peak < 100e6, peak


@pytest.mark.parametrize('max_exact', [2000, 10])  # exact and local paths
def test_threads_give_the_same_contour_bit_for_bit(max_exact):
    """compute(pool): the GP's chunks on worker threads, each independent of the others, so
    every array equals the one-thread result exactly (dmdsm process uses two threads,
    fusion_node one, and they must agree)."""
    from concurrent.futures import ThreadPoolExecutor

    x, v = circle(36, step_deg=9.0)
    x = np.concatenate([x, x + [0, 0, 0.001]])
    v = np.concatenate([v, v])
    m = ContourModel(ContourConfig(per_gap=3, max_exact=max_exact, chunk=7))  # many chunks
    m.add(x, np.tile(1e-12 * np.eye(3), (72, 1, 1)), scan_id=np.repeat([0, 1], 36),
          seq=np.arange(72), direction=v)
    ref = m.compute()
    with ThreadPoolExecutor(max_workers=3) as pool:
        got = m.compute(pool)
    paced = m.compute(PacedExecutor(0.5))  # fusion_node's contour thread, sleeping between
    for name in ('positions', 'cov', 'sigma', 'variance', 'band', 'normal', 'seq'):
        assert getattr(got, name).tobytes() == getattr(ref, name).tobytes(), name
        assert getattr(paced, name).tobytes() == getattr(ref, name).tobytes(), name


def test_a_worker_error_reaches_the_caller(monkeypatch):
    from concurrent.futures import ThreadPoolExecutor

    import dmdsm_fusion.contour as contour_mod

    x, v = circle(30)
    m = ContourModel(ContourConfig(per_gap=3, max_exact=10, chunk=5))
    m.add(x, np.tile(1e-12 * np.eye(3), (30, 1, 1)), scan_id=0, seq=np.arange(30),
          direction=v)

    def boom(self, q):
        raise FloatingPointError('simulated')

    monkeypatch.setattr(contour_mod.GPImplicitSurface, '_local_fit', boom)
    with ThreadPoolExecutor(max_workers=2) as pool, \
            pytest.raises(FloatingPointError, match='simulated'):
        m.compute(pool)
    with pytest.raises(FloatingPointError, match='simulated'):
        m.compute(PacedExecutor(0.5))


class _Waits:
    """A stop event that records the pauses asked of it (and never waits)."""

    def __init__(self) -> None:
        self.asked: list[float] = []

    def wait(self, seconds: float) -> bool:
        self.asked.append(seconds)
        return False


def test_paced_executor_pauses_in_proportion_to_the_work():
    """duty d: after a task of t seconds it pauses t (1/d - 1): at most d of the thread's
    time is work. duty 1 never pauses; a bad duty is refused."""
    import time

    stop = _Waits()
    pace = PacedExecutor(0.25, stop)
    spent = []

    def work(n):
        t0 = time.monotonic()
        s = sum(range(n))
        spent.append(time.monotonic() - t0)
        return s

    futures = [pace.submit(work, n) for n in (10_000, 200_000)]
    assert [f.result() for f in futures] == [sum(range(10_000)), sum(range(200_000))]
    assert len(stop.asked) == 2
    for asked, t in zip(stop.asked, spent):
        assert asked >= 3.0 * t  # 1/0.25 - 1 = 3 times the task's own time
    never = _Waits()
    PacedExecutor(1.0, never).submit(work, 1000)
    assert never.asked == []
    with pytest.raises(ValueError, match='duty'):
        PacedExecutor(0.0)
