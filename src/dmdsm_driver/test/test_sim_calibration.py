"""Calibration regression: the paper's integer-index method on aluminum_slot lands near Table I.

Loose bands (5 seeds x 37 points): a change to the sensor defaults that moves the single-modality
contour errors far from the paper's 0.06 +- 0.06 mm (OA) and 0.15 +- 0.11 mm (US) must fail.
"""

from dmdsm_driver.calibrate_sim import run


def test_integer_index_errors_near_table_1():
    res = run('aluminum_slot', repeats=5)
    oa_mean, oa_std = res['oa']
    us_mean, us_std = res['us']
    assert 0.04 < oa_mean < 0.09 and 0.03 < oa_std < 0.09
    assert 0.10 < us_mean < 0.20 and 0.07 < us_std < 0.16
    assert oa_std > 0.7 * oa_mean          # heavy-tailed OA errors (mean ~ std)
    # the better reference does better on OA, and fusion at least matches the best modality
    assert res['oa_refined'][0] < oa_mean
    assert res['fused_refined'][0] <= res['oa_refined'][0] + 0.002
