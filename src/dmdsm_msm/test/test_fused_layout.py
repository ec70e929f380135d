"""msm_node keeps fused rows in the layout of the first fused cloud (no graph)."""

import numpy as np
import pytest

from dmdsm_msm.msm_node import _in_layout

FIRST = np.dtype([('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('seq', '<u4')])


def test_rows_of_another_layout_are_copied_by_name():
    other = np.dtype({'names': ['seq', 'z', 'y', 'x', 'extra'],
                      'formats': ['<u4', '<f8', '<f4', '<f4', '<f4'],
                      'offsets': [0, 8, 16, 24, 32], 'itemsize': 40})
    rows = np.zeros(3, other)
    rows['x'], rows['y'], rows['z'], rows['seq'] = [1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12]
    out = _in_layout(rows, FIRST)
    assert out.dtype == FIRST
    for name in FIRST.names:
        np.testing.assert_array_equal(out[name], rows[name])
    # and the map thread's array from such rows equals the converted rows
    rebuilt = np.array([r for r in out], dtype=FIRST)
    np.testing.assert_array_equal(rebuilt, out)


def test_missing_field_is_refused_with_its_name():
    rows = np.zeros(2, np.dtype([('x', '<f4'), ('y', '<f4'), ('seq', '<u4')]))
    with pytest.raises(ValueError, match='z'):
        _in_layout(rows, FIRST)
