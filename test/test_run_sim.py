"""`dmdsm run --sim`: the simulated sensor on a real pty, read by the real driver_node, through
the live graph into a recording that holds every stage topic and scores like the offline
pipeline."""

import json
from pathlib import Path

from dmdsm_bringup.cli import main
from dmdsm_driver.bag import BagReader
from dmdsm_driver.scene import load_scene, scene_path

ROOT = Path(__file__).resolve().parents[1]


def test_run_sim_records_every_stage_and_matches_offline(tmp_path):
    bag, fig, met = tmp_path / 'bag', tmp_path / 'wb.png', tmp_path / 'm.json'
    rc = main(['run', '--sim', 'water_bottle', '--record', str(bag), '--figure', str(fig),
               '--metrics', str(met), '--rate', '50'])
    assert rc == 0
    n = load_scene(scene_path('water_bottle')).n_points
    with BagReader(bag) as r:
        counts = {t: i.count for t, i in r.topics.items()}
    assert counts['/dmdsm/raw'] == n
    assert counts['/dmdsm/sim/truth'] == n
    assert counts['/dmdsm/tof/points'] == n
    assert counts['/dmdsm/fusion/points'] == n
    assert counts['/dmdsm/fusion/contour'] >= 1
    assert counts['/diagnostics'] >= 1
    metrics = json.loads(met.read_text())
    assert metrics['live_equals_offline'] is True, metrics['live_vs_offline']
    assert metrics['n_pulses'] == n
    assert fig.stat().st_size > 10_000


def test_run_rejects_two_sources_and_missing_inputs(tmp_path, capsys):
    assert main(['run', '--sim', 'water_bottle', '--play', 'x']) == 2
    assert main(['run', '--play', str(tmp_path / 'nothing')]) == 2
    assert main(['run', '--sim', 'water_bottle', '--metrics', str(tmp_path / 'm.json')]) == 2
    assert 'error' in capsys.readouterr().err


def test_run_composed_stages_in_one_process_same_results(tmp_path):
    """--composed: tof/fusion/msm as one `stages` process; the recording holds every stage
    and still equals the offline pipeline field for field."""
    bag, met = tmp_path / 'bag', tmp_path / 'm.json'
    rc = main(['run', '--sim', 'water_bottle', '--composed', '--record', str(bag),
               '--metrics', str(met), '--rate', '50'])
    assert rc == 0
    logs = sorted(p.name for p in (tmp_path / 'logs').glob('*.log'))
    assert any(n.startswith('stages-') for n in logs), logs
    assert not any(n.startswith(('tof_node', 'fusion_node', 'msm_node')) for n in logs), logs
    stages_log = next((tmp_path / 'logs').glob('stages-*.log')).read_text()
    for node in ('[tof_node]: ready', '[fusion_node]: ready', '[msm_node]: ready'):
        assert node in stages_log
    n = load_scene(scene_path('water_bottle')).n_points
    with BagReader(bag) as r:
        counts = {t: i.count for t, i in r.topics.items()}
    assert counts['/dmdsm/fusion/points'] == n and counts['/dmdsm/msm/map'] >= 1
    metrics = json.loads(met.read_text())
    assert metrics['live_equals_offline'] is True, metrics['live_vs_offline']


def test_ctrl_c_before_the_end_exits_130_with_the_bag_closed(tmp_path):
    """SIGINT while a finite source runs: every process stopped, the bag closed and readable
    (what was recorded so far), exit code 130 (interrupted), no figure or metrics claimed."""
    import signal
    import subprocess
    import sys
    import time

    from dmdsm_common.testing import loopback_env, pick_domain_id

    bag, met = tmp_path / 'bag', tmp_path / 'm.json'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'dmdsm_bringup.cli', 'run', '--sim', 'water_bottle', '--rate',
         '2', '--record', str(bag), '--metrics', str(met)],
        env=loopback_env(pick_domain_id()), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    lines: list[str] = []
    deadline = time.monotonic() + 120
    assert proc.stdout is not None
    for line in proc.stdout:  # the recorder is up once the graph says so
        lines.append(line)
        if 'pulses fused' in line or time.monotonic() > deadline:
            break
    time.sleep(3.0)  # ~6 of the 20 pulses at 2/s
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    text = ''.join(lines) + out
    assert proc.returncode == 130, text
    assert 'interrupted' in text and not met.exists()
    n = load_scene(scene_path('water_bottle')).n_points
    with BagReader(bag) as r:
        raw = r.topics['/dmdsm/raw'].count
    assert 0 < raw < n, text


def test_play_of_a_processed_bag_replays_its_inputs_only(tmp_path):
    """A bag written by `dmdsm process` (or recorded from a live graph) holds every stage's
    output besides the RawScans; `dmdsm run --play` plays the inputs only, so the nodes it
    starts see each pulse once and the recording holds each stage's output once."""
    processed, rec = tmp_path / 'processed', tmp_path / 'rec'
    assert main(['process', str(ROOT / 'bags' / 'water_bottle'), '-o', str(processed)]) == 0
    with BagReader(processed) as r:
        assert r.topics['/dmdsm/fusion/points'].count == 20  # what would be played twice
    assert main(['run', '--play', str(processed), '--record', str(rec), '--rate', '4']) == 0
    with BagReader(rec) as r:
        counts = {t: i.count for t, i in r.topics.items()}
    assert counts['/dmdsm/raw'] == 20
    assert counts['/dmdsm/tof/points'] == 20 and counts['/dmdsm/fusion/points'] == 20
