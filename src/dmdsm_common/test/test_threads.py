"""The one-BLAS-thread default: each dmdsm package sets it before numpy loads OpenBLAS, and a
value the user set wins. Fresh interpreters, so the test process's own numpy does not count."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dmdsm_common.threads import BLAS_THREAD_VARS

PROBE = ('import {pkg}, numpy, scipy.linalg; from threadpoolctl import threadpool_info; '
         'import json; print(json.dumps([i["num_threads"] for i in threadpool_info()]))')


def _pools(pkg: str, **env: str) -> list[int]:
    clean = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARS}
    clean.update(env)
    out = subprocess.run([sys.executable, '-c', PROBE.format(pkg=pkg)], env=clean,
                         capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize('pkg', ['dmdsm_tof', 'dmdsm_fusion', 'dmdsm_msm', 'dmdsm_driver',
                                 'dmdsm_bringup'])
def test_package_import_gives_one_blas_thread(pkg: str) -> None:
    pools = _pools(pkg)
    assert pools and all(n == 1 for n in pools), pools


def test_numpy_alone_is_multi_threaded_here() -> None:
    """The control: without a dmdsm import first OpenBLAS starts one thread per core (up to
    its build's limit), so the test above is not passing by default."""
    pools = _pools('json')
    assert max(pools) >= min(2, os.cpu_count() or 1), pools


def test_user_setting_wins() -> None:
    pools = _pools('dmdsm_tof', OPENBLAS_NUM_THREADS='2')
    assert 2 in pools, pools
