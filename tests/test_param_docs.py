"""docs/nodes.md's parameter tables are the declarations; the recorder's help names commands."""

import subprocess
import sys
from pathlib import Path

import pytest

from tools_loader import load_tool

param_docs = load_tool('param_docs')

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.mark.pure
def test_nodes_page_parameter_tables_equal_the_generated_ones():
    text = (ROOT / param_docs.PAGE).read_text(encoding='utf-8')
    assert param_docs.replace_block(text, param_docs.parameter_tables()) == text, \
        f'{param_docs.PAGE} parameter tables drifted from the ParamSpec declarations: ' \
        'run `make param-docs`'


@pytest.mark.pure
@pytest.mark.parametrize('node, names', [
    ('range_estimator', ['diagnostics_rate_hz', 'frame_id', 'max_rate_hz']),
    ('sliding_mode_controller', ['diagnostics_rate_hz', 'trigger']),
    ('plant_sim', ['field_of_view', 'min_range', 'max_range', 'frame_id']),
])
def test_every_declared_parameter_has_a_row(node, names):
    module = dict(param_docs.NODES)[node]
    specs = __import__(module, fromlist=['PARAMS']).PARAMS
    tables = param_docs.parameter_tables()
    section = tables.split(f'`{node}` (shipped YAML')[1].split('\n\n`')[0]
    rows = [line.split(' | ')[0].strip('| `') for line in section.splitlines()
            if line.startswith('| `')]
    assert rows == [s.name for s in specs]
    assert set(names) <= set(rows)


@pytest.mark.graph
def test_check_mode_reports_drift(tmp_path):
    readme = tmp_path / 'nodes.md'
    readme.write_text(f'# x\n{param_docs.BEGIN}\n| stale |\n{param_docs.END}\ntail\n')
    assert param_docs.main(['--check', str(readme)]) == 1
    assert param_docs.main([str(readme)]) == 0
    assert param_docs.main(['--check', str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith('# x\n') and text.endswith('tail\n') and '| stale |' not in text
    readme.write_text('no markers')
    assert param_docs.main([str(readme)]) == 2


@pytest.mark.process
def test_record_help_names_the_repair_command_not_a_function():
    proc = subprocess.run([str(BIN / 'record'), '--help'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    flat = ' '.join(proc.stdout.split())
    assert 'auv-servo bag repair' in flat and 'repair_bag()' not in flat
