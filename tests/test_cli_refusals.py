"""Refusals and labels of the ``auv-servo`` command line: a run never replaces the metrics of
another run's bag without ``--overwrite``; ``analyze --compare`` labels tell the bags apart."""

from __future__ import annotations

from pathlib import Path

import pytest

from auv_plant_sim import cli
from auv_plant_sim.analysis.cli import bag_labels


def _old_run(out: Path) -> dict[str, bytes]:
    """A folder holding another run: its bag and its metrics.json."""
    (out / 'bag').mkdir(parents=True)
    (out / 'bag' / 'bag_0.mcap').write_bytes(b'old bag')
    (out / 'bag' / 'metadata.yaml').write_text('old: metadata\n')
    (out / 'metrics.json').write_text('{"old": true}\n')
    return {str(p.relative_to(out)): p.read_bytes() for p in out.rglob('*') if p.is_file()}


@pytest.mark.pure
def test_run_without_recording_refuses_a_folder_holding_another_runs_bag(tmp_path, capfd):
    out = tmp_path / 'R'
    before = _old_run(out)
    capfd.readouterr()
    assert cli.main(['run', '--no-record', '--duration', '1', '--out', str(out)]) == 2
    out_text, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('auv-servo: error: '), err
    assert f'{out / "bag"}' in lines[0] and '--overwrite' in lines[0], err
    assert 'Traceback' not in err and out_text == ''
    after = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob('*') if p.is_file()}
    assert after == before       # nothing written


@pytest.mark.pure
@pytest.mark.parametrize('paths, labels', [
    (['out/a/bag', 'out/b/bag'], ['a', 'b']),                       # the run folders' names
    (['x/run/bag', 'y/run/bag'], ['x/run', 'y/run']),               # shortest distinct suffix
    (['x/run/bag', 'y/run/bag', 'z/other/bag'], ['x/run', 'y/run', 'other']),
    (['out/a/bag/', 'out/b/bag/bag_0.mcap'], ['a', 'b']),            # a bag's .mcap file
    (['runs/fast.mcap', 'runs/slow.mcap'], ['fast.mcap', 'slow.mcap']),  # lone files
    (['out/a/bag', 'out/a/bag'], ['a', 'a (2)']),                   # the same bag twice
    (['bag', 'old/bag'], ['bag', 'old']),
    (['out/reest', 'out/run/bag'], ['reest', 'run']),
])
def test_compare_labels_tell_the_bags_apart(paths, labels):
    assert bag_labels(paths) == labels
