"""Every fixture bag replayed through the live graph (separate processes, real DDS), recorded,
and compared with the offline pipeline (`dmdsm process`) on the same bag: identical labels,
positions equal to 1e-9 m. Plus the paper's targets on the fixtures (Table I, Table II)."""

from pathlib import Path

import pytest

from dmdsm_bringup import graph, pipeline
from dmdsm_bringup.compare import compare_live_offline

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ['aluminum_slot', 'water_bottle', 'coke_bottle', 'multi_material_blocks',
            'wire_cutter', 'conditioner_bottle', 'eraser']
# Paper Table II, LNF + MBS column: ours must not fall below it (nor below 98 %).
PAPER_LNF_MBS = {'coke_bottle': 1.0, 'water_bottle': 1.0, 'multi_material_blocks': 0.98,
                 'wire_cutter': 1.0, 'conditioner_bottle': 1.0, 'eraser': 1.0}


@pytest.fixture(scope='module')
def offline() -> dict:
    return {name: pipeline.run(ROOT / 'bags' / name) for name in FIXTURES}


@pytest.mark.parametrize('name', FIXTURES)
def test_live_graph_equals_offline_pipeline(name, offline, tmp_path):
    record = tmp_path / 'live'
    opts = graph.RunOptions(source='play', bag=ROOT / 'bags' / name, record=record, rate=0.0,
                            log_dir=tmp_path / 'logs', timeout_s=300.0)
    report = graph.run(opts, say=lambda *_: None)
    result = offline[name]
    assert report.fused_messages == sum(1 for p in result.pulses if p.tof is not None)
    same = compare_live_offline(record, result)
    assert same.ok, same.summary
    assert same.max_position_diff_m <= 1e-9
    assert same.label_mismatches == 0


def test_table1_fused_error_on_aluminum_slot(offline):
    err = offline['aluminum_slot'].metrics['contour_error_mm']
    assert err['fused']['n'] >= 30
    assert err['fused']['mean'] <= 0.05
    assert err['fused']['mean'] < err['oa']['mean']
    assert err['fused']['mean'] < err['us']['mean']


@pytest.mark.parametrize('name', sorted(PAPER_LNF_MBS))
def test_table2_lnf_mbs_tpr(name, offline):
    tpr = offline[name].metrics.get('tpr')
    assert tpr is not None, offline[name].metrics.get('msm', 'no MSM stage ran')
    assert tpr['lnf_mbs'] >= max(0.98, PAPER_LNF_MBS[name])
    assert tpr['lnf_mbs'] >= tpr['lnf'] and tpr['lnf_mbs'] >= tpr['mbs']
