"""The shipped default parameter files equal the nodes' parameter tables."""

from pathlib import Path

import yaml

from dmdsm_bringup import pipeline
from dmdsm_bringup.paramfiles import expected_files, markdown, node_tables

SRC = Path(__file__).resolve().parents[2]


def test_shipped_parameter_files_match_the_tables():
    for path, text in expected_files(SRC).items():
        assert path.read_text() == text, f'{path} is stale: python -m dmdsm_bringup.paramfiles'


def test_parameter_docs_are_current():
    assert (SRC.parent / 'docs' / 'parameters.md').read_text() == markdown()


def test_parameter_files_parse_to_the_defaults():
    for (pkg, node), table in node_tables().items():
        data = yaml.safe_load((SRC / pkg / 'config' / f'{node}.yaml').read_text())
        values = data[node]['ros__parameters']
        assert set(values) == set(table)
        for name, spec in table.items():
            assert spec.check(name, values[name]) == spec.default


def test_offline_pipeline_reads_the_combined_file(tmp_path):
    combined = SRC / 'dmdsm_bringup' / 'config' / 'dmdsm.yaml'
    assert pipeline.node_params(str(combined)) == pipeline.node_params(None)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('tof_node:\n  ros__parameters:\n    snr_min: -3.0\n')
    try:
        pipeline.node_params(str(bad))
    except pipeline.PipelineError as exc:
        assert 'snr_min' in str(exc)
    else:
        raise AssertionError('an out-of-range parameter was accepted')
