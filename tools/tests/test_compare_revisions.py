"""The table and verdict logic of tools/compare_revisions.py (no benchmark runs here)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure

PATH = Path(__file__).resolve().parents[1] / 'compare_revisions.py'
_spec = importlib.util.spec_from_file_location('compare_revisions', PATH)
assert _spec is not None and _spec.loader is not None
cr = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cr)


@pytest.mark.parametrize('base, current, better, kind, expected', [
    (100.0, 120.0, 'higher', 'timing', 'better'),
    (100.0, 80.0, 'higher', 'timing', 'worse'),
    (100.0, 105.0, 'higher', 'timing', 'same'),       # within the timing tolerance
    (100.0, 95.0, 'lower', 'timing', 'same'),
    (2.0, 1.0, 'lower', 'timing', 'better'),
    (1.0, 2.0, 'lower', 'timing', 'worse'),
    (-0.02, 0.01, 'lower_abs', 'exact', 'better'),    # magnitude, not sign
    (0.01, -0.02, 'lower_abs', 'exact', 'worse'),
    (0.0123, 0.0123, 'lower_abs', 'exact', 'same'),
    (0.0123, 0.0124, 'lower', 'exact', 'worse'),      # exact figures: no 10 % slack
    (math.inf, 12.0, 'lower', 'exact', 'better'),     # settled now, never before
    (12.0, math.inf, 'lower', 'exact', 'worse'),
    (None, 1.0, 'higher', 'timing', 'n/a'),
])
def test_verdict(base, current, better, kind, expected):
    assert cr.verdict(base, current, better, kind) == expected


def test_best_of_follows_the_direction():
    assert cr.best_of([1.0, 3.0, None, 2.0], 'higher') == 3.0
    assert cr.best_of([1.0, 3.0, 2.0], 'lower') == 1.0
    assert cr.best_of([-0.5, 0.2, 0.3], 'lower_abs') == 0.2
    assert cr.best_of([None, math.nan], 'lower') is None


def test_rows_keep_figures_of_one_side_as_na_and_pick_the_best_run():
    fig = ('graph: events, no bag, real-time factor', 'x', 'higher', 'timing')
    base = {'bench_graph#0': [(*fig, 90.0)], 'bench_graph#1': [(*fig, 93.0)]}
    current = {'bench_graph#0': [(*fig, 60.0), ('graph: thread only', 'x', 'higher',
                                                  'timing', 50.0)],
               'bench_graph#1': [(*fig, 63.0)]}
    rows = cr.compare_rows(base, current)
    assert [r['figure'] for r in rows] == [fig[0], 'graph: thread only']
    assert rows[0]['base'] == 93.0 and rows[0]['current'] == 63.0
    assert rows[0]['ratio'] == pytest.approx(63.0 / 93.0)
    assert rows[0]['verdict'] == 'worse'
    assert rows[0]['base_runs'] == [90.0, 93.0]
    assert rows[1]['verdict'] == 'n/a' and rows[1]['base'] is None
    table = cr.format_table(rows)
    assert '0.677' in table and 'worse (higher)' in table
    assert table.splitlines()[-1] == '0 better, 0 same, 1 worse, 1 n/a'


def test_graph_rows_of_both_revisions_map_to_the_same_figures():
    old = {'rows': [dict(executor='events', recording=True, real_time_factor=80.0,
                         final_error_m=0.01)]}
    new = {'rows': [dict(executor='events', recording='same', real_time_factor=70.0,
                         final_error_m=0.01),
                    dict(executor='events', recording='thread', real_time_factor=60.0,
                         final_error_m=0.01)]}
    assert cr._graph(old)[0][0] == cr._graph(new)[0][0] == 'graph: events, bag, real-time factor'
    assert cr._graph(new)[2][0] == 'graph: events, bag (thread), real-time factor'
    # since the drained recorder is shipped, its rows say so: the shipped path is 'bag'
    drained = {'rows': [dict(executor='events', recording=r, shipped_recording=r == 'drain',
                             real_time_factor=70.0, final_error_m=0.01)
                        for r in (False, 'drain', 'same')]}
    labels = [f[0] for f in cr._graph(drained)][::2]
    assert labels == ['graph: events, no bag, real-time factor',
                      'graph: events, bag, real-time factor',
                      'graph: events, bag (same), real-time factor']


def test_demo_figures_parse_the_printed_run_table_and_metrics():
    stdout = ('final error       +0.0123 m\nreal-time factor  41.5x\n'
              'settling time     not settled (band +-0.176 m: noise floor, 2 sigma)\n'
              '.venv/bin/auv-servo analyze out/demo/bag --out out/demo/analysis\n'
              'final error       +9.9000 m\n')            # the analysis table: not the run's
    metrics = {'bags': [{'final_error_m': 0.0123, 'late_p2p_m': 0.05, 'settling_time_s': None,
                         'overshoot_m': 0.1, 'iae_m_s': 3.0}]}
    figs = {f[0]: f[4] for f in cr.demo_figures(stdout, metrics)}
    assert [f[0] for f in cr.demo_figures(stdout, metrics)].count('demo: run final error') == 1
    assert figs['demo: run final error'] == pytest.approx(0.0123)
    assert figs['demo: run real-time factor (with bag)'] == pytest.approx(41.5)
    assert figs['demo: run settling time [noise-floor band]'] == math.inf
    assert figs['demo: analyze settling time [2 % band]'] == math.inf   # no rule: e562f81's
    old = cr.demo_figures('settling time (2 %)   47.05 s\n', None)
    assert ('demo: run settling time [2 % band]', 's', 'lower', 'exact', 47.05) in old
    assert figs['demo: analyze late p2p'] == pytest.approx(0.05)
    assert json.loads(json.dumps(cr.jsonable({'x': [math.inf]}))) == {'x': ['inf']}
