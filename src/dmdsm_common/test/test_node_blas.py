"""A node process limits its BLAS pools (``dmdsm_common.node.limit_blas_threads``)."""

import json
import os
import subprocess
import sys

import pytest

PROBE = ('import json, numpy\n'
         'from threadpoolctl import threadpool_info\n'
         'from dmdsm_common.node import limit_blas_threads\n'
         'n = limit_blas_threads()\n'
         'print(json.dumps([n, [p["num_threads"] for p in threadpool_info()'
         ' if p["user_api"] == "blas"]]))\n')


def _probe(value):
    env = dict(os.environ, OPENBLAS_NUM_THREADS='2')  # a pool of two before the limit
    env.pop('DMDSM_NODE_BLAS_THREADS', None)
    if value is not None:
        env['DMDSM_NODE_BLAS_THREADS'] = value
    out = subprocess.run([sys.executable, '-c', PROBE], env=env, capture_output=True,
                         text=True, timeout=60, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize(('value', 'limit', 'threads'),
                         [(None, 1, 1), ('2', 2, 2), ('0', 0, 2), ('junk', 1, 1)])
def test_blas_pool_is_limited(value, limit, threads):
    n, pools = _probe(value)
    assert n == limit
    assert pools and all(t == threads for t in pools)
