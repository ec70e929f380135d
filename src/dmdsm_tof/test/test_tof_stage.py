"""The ToF stage shared by tof_node and dmdsm process: row independence, rejection reasons."""

from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message

from dmdsm_common.messages import raw_to_arrays
from dmdsm_driver.bag import BagReader
from dmdsm_msgs.msg import RawScan
from dmdsm_tof.stage import TOF_DTYPE, ToFStage, reason_key

BAGS = Path(__file__).resolve().parents[3] / 'bags'


def _raws(name: str) -> list:
    with BagReader(BAGS / name) as r:
        return [deserialize_message(x.data, RawScan) for x in r.records(['/dmdsm/raw'])]


def test_a_pulse_gives_the_same_rows_alone_or_in_any_batch():
    msgs = _raws('wire_cutter')
    stage = ToFStage()
    together = stage.process_messages(msgs)
    alone = [stage.process_messages([m])[0] for m in msgs]
    halves = stage.process_messages(msgs[:17]) + stage.process_messages(msgs[17:])
    for (a, _), (b, _), (c, _) in zip(together, alone, halves):
        assert a.tobytes() == b.tobytes() == c.tobytes()
    assert all(rows.dtype == TOF_DTYPE for rows, _ in together)
    n_rows = sum(len(rows) for rows, _ in together)
    assert n_rows > len(msgs)  # the wire cutter has OA and US echoes: more rows than pulses


def test_rows_are_grouped_by_pulse_oa_before_us():
    msgs = _raws('aluminum_slot')
    out = ToFStage().process(raw_to_arrays(msgs))
    assert np.all(np.diff(out.pulse) >= 0)
    for i in range(len(msgs)):
        rows = out.rows_of(i)
        assert list(rows['modality']) == sorted(rows['modality'])
        assert np.all(rows['seq'] == msgs[i].seq)


def test_bad_pulses_get_reasons_and_no_rows():
    msgs = _raws('aluminum_slot')[:4]
    msgs[1].position.x = float('nan')
    msgs[2].sample_rate = 20e6
    results = ToFStage().process_messages(msgs)
    assert results[0][0] is not None and results[3][0] is not None
    assert results[1] == (None, 'position contains NaN/Inf')
    assert results[2][0] is None and 'sample rate' in results[2][1]
    assert reason_key(results[1][1]) == 'position_contains_nan_inf'
    assert reason_key('wrong voltage length 12 (expected 4096)') == 'wrong_voltage_length'


def test_mixed_lengths_are_processed_in_runs_in_order():
    msgs = _raws('aluminum_slot')[:3]
    short = RawScan()
    short.seq, short.sample_rate = 99, 40e6
    short.voltage = msgs[0].voltage[:100]
    short.direction.z = 1.0
    results = ToFStage().process_messages([msgs[0], short, msgs[1], msgs[2]])
    assert [r[0] is None for r in results] == [False, True, False, False]
    assert 'wrong voltage length' in results[1][1]


def test_huge_finite_covariance_rejects_that_pulse_alone():
    """One pulse whose covariance is finite but too large to check (all nine entries
    1.7e308; it made the batch's eigenvalue check raise, and every pulse of the batch was
    rejected as unreadable): that pulse alone is rejected, with its reason, and every other
    pulse gives exactly the rows it gives without it."""
    msgs = _raws('aluminum_slot')
    stage = ToFStage()
    want = stage.process_messages(msgs)
    assert all(rows is not None for rows, _ in want)
    for k, field in [(0, 'position_covariance'), (17, 'position_covariance'),
                     (36, 'direction_covariance')]:
        bad = _raws('aluminum_slot')[k]
        setattr(bad, field, [1.7e308] * 9)
        batch = msgs[:k] + [bad] + msgs[k + 1:]
        got = stage.process_messages(batch)
        assert got[k][0] is None
        assert got[k][1] == f'{field} overflows (max |entry| 1.7e+308 > 4.25e+37)'
        for i, ((rows, reason), (ref, _)) in enumerate(zip(got, want)):
            if i != k:
                assert reason is None, (k, i, reason)
                assert rows.tobytes() == ref.tobytes(), (k, i)
        out = stage.process(raw_to_arrays(batch))  # the arrays path (dmdsm process)
        assert list(np.flatnonzero(~out.accepted)) == [k]
        without = stage.process(raw_to_arrays(msgs[:k] + msgs[k + 1:]))
        assert out.points.tobytes() == without.points.tobytes()
