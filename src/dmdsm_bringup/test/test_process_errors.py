"""`dmdsm process` on damaged bags: a clear error and exit code 2, never a traceback."""

import shutil
from pathlib import Path

import pytest

from dmdsm_bringup.cli import EXIT_USAGE, main

BAGS = Path(__file__).resolve().parents[3] / 'bags'


@pytest.mark.parametrize('damage', ['no_metadata', 'truncated', 'not_a_bag', 'missing'])
def test_process_reports_damaged_bags(damage, tmp_path, capsys):
    bag = tmp_path / 'bag'
    if damage != 'missing':
        shutil.copytree(BAGS / 'water_bottle', bag)
    if damage == 'no_metadata':
        (bag / 'metadata.yaml').unlink()
    elif damage == 'truncated':
        mcap = next(bag.glob('*.mcap'))
        data = mcap.read_bytes()
        mcap.write_bytes(data[: len(data) // 2])
    elif damage == 'not_a_bag':
        for f in bag.iterdir():
            f.unlink()
    rc = main(['process', str(bag), '-o', str(tmp_path / 'out')])
    err = capsys.readouterr().err
    assert rc == EXIT_USAGE, err
    assert 'dmdsm process: error:' in err and 'Traceback' not in err
    assert not (tmp_path / 'out').exists()
