"""`dmdsm` CLI: errors that say what to do (exit 2, checked before any work), and a note
when the material/structure map cannot be made."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dmdsm_bringup.cli import EXIT_OK, EXIT_USAGE, main
from dmdsm_driver.scene import SCENE_NAMES

BAGS = Path(__file__).resolve().parents[3] / 'bags'

#: a scene whose classes (PET over water / air, aluminium) no shipped model has
MIXED_SCENE = """\
frame_id: base
sound_speed: 343.0
seed: 1
objects:
  - name: bottle
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    radius: 0.033
    height: 0.20
    wall: {material: pet, thickness: 0.0003}
    fill: {material: water, level: 0.09}
  - name: block
    shape: box
    center: [0.0, 0.05, 0.02]
    size: [0.04, 0.02, 0.04]
    material: aluminum
scans:
  - type: line
    start: [0.043, 0.0, 0.02]
    end: [0.043, 0.0, 0.18]
    beam: [-1.0, 0.0, 0.0]
    points: 12
"""


def test_unknown_scene_name_lists_the_shipped_scenes(tmp_path, capsys):
    assert main(['simulate', 'water_botle', '-o', str(tmp_path / 'x')]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert 'no scene water_botle' in err and 'Errno' not in err
    assert all(name in err for name in SCENE_NAMES)
    assert main(['run', '--sim', 'water_botle']) == EXIT_USAGE
    assert 'water_bottle' in capsys.readouterr().err
    assert not (tmp_path / 'x').exists()


@pytest.mark.parametrize('verb', ['process', 'plot'])
def test_figure_format_refused_before_any_work(verb, tmp_path, capsys):
    out = tmp_path / 'out'
    argv = (['process', str(BAGS / 'water_bottle'), '-o', str(out), '--figure',
             str(tmp_path / 'fig.xyz')] if verb == 'process'
            else ['plot', str(BAGS / 'water_bottle'), '-o', str(tmp_path / 'fig.xyz')])
    assert main(argv) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "unknown image format 'xyz'" in err and 'png' in err and 'Traceback' not in err
    # nothing was processed or drawn: no OUT (a re-run would meet "output exists"), no figure
    assert not out.exists() and not (tmp_path / 'fig.xyz').exists()


def test_output_files_that_are_directories_refused(tmp_path, capsys):
    assert main(['process', str(BAGS / 'water_bottle'), '-o', str(tmp_path / 'out'),
                 '--metrics', str(tmp_path)]) == EXIT_USAGE
    assert 'is a directory' in capsys.readouterr().err
    assert not (tmp_path / 'out').exists()
    assert main(['train', str(BAGS / 'water_bottle'), '-o', str(tmp_path)]) == EXIT_USAGE
    assert 'is a directory' in capsys.readouterr().err


def test_no_model_for_the_bags_classes_is_said_and_model_option_fixes_it(tmp_path, capsys):
    """A bag whose classes no shipped model has: `process` says on stderr why OUT has no map
    (and how to give a model); --model with a model of those classes gives the map."""
    scene = tmp_path / 'mixed.yaml'
    scene.write_text(MIXED_SCENE)
    bag = tmp_path / 'bag'
    assert main(['simulate', str(scene), '-o', str(bag)]) == EXIT_OK
    capsys.readouterr()
    assert main(['process', str(bag), '-o', str(tmp_path / 'o1'),
                 '--metrics', str(tmp_path / 'm1.json')]) == EXIT_OK
    err = capsys.readouterr().err
    assert 'no material/structure map' in err and '--model' in err
    assert 'tpr' not in json.loads((tmp_path / 'm1.json').read_text())
    model = tmp_path / 'mixed.model.npz'
    assert main(['train', str(bag), '-o', str(model), '--windows', '']) == EXIT_OK
    capsys.readouterr()
    assert main(['process', str(bag), '-o', str(tmp_path / 'o2'), '--model', str(model),
                 '--metrics', str(tmp_path / 'm2.json')]) == EXIT_OK
    assert 'no material/structure map' not in capsys.readouterr().err
    metrics = json.loads((tmp_path / 'm2.json').read_text())
    assert set(metrics['tpr']) == {'initial', 'lnf', 'mbs', 'lnf_mbs'}
    assert main(['plot', str(bag), '-o', str(tmp_path / 'f.png'), '--model',
                 str(tmp_path / 'none.npz')]) == EXIT_USAGE
    assert 'not found' in capsys.readouterr().err
