"""docs/paper_vs_ours.md and docs/beyond_the_paper.md agree with the committed
docs/paper_summary.json.

The summary is the output of a full ``auv-servo reproduce`` (32 seeds x 300 s per noisy case,
robustness 8 seeds x 120 s); ``make paper-docs`` copies it and renders the marked blocks.
"""

from __future__ import annotations

import json

import pytest

from tools_loader import load_tool
from auv_plant_sim.paper.claims import CLAIMS
from auv_plant_sim.paper.robustness import ROBUST_FACTORS, ROBUST_PARAMS
from auv_plant_sim.paper.cases import PAPER_CASES

paper_docs = load_tool('paper_docs')

REPO = paper_docs.REPO


@pytest.fixture(scope='module')
def summary():
    return json.loads((REPO / paper_docs.SUMMARY).read_text())


@pytest.mark.pure
@pytest.mark.parametrize('path', list(paper_docs.TARGETS))
def test_docs_equal_the_rendering_of_the_committed_summary(summary, path):
    shown = {s for sections in paper_docs.TARGETS.values() for s in sections}
    assert shown == set(paper_docs.RENDER)                              # every section is shown
    text = (REPO / path).read_text()
    assert text == paper_docs.rewrite(text, summary, paper_docs.TARGETS[path]), \
        f'{path} is stale: run `make paper-docs`'


@pytest.mark.pure
def test_committed_summary_is_a_full_ensemble(summary):
    assert [c['key'] for c in summary['claims']] == [cl.key for cl in CLAIMS]
    assert set(summary['cases']) == set(PAPER_CASES)
    for c, cl in zip(summary['claims'], CLAIMS):
        noisy = any(PAPER_CASES[n].sonar.noise_model != 'none' for n in cl.cases)
        assert c['seeds'] >= (32 if noisy else 1)
        if cl.stability:
            assert c['window_s'] >= 300.0
        assert c['verdict'] in ('yes', 'partly', 'no')
    variants = {(v['param'], v['factor']) for v in summary['robustness']['variants']}
    assert variants == {(p, f) for p in ROBUST_PARAMS for f in ROBUST_FACTORS}


@pytest.mark.pure
def test_robustness_verdicts_follow_the_analytic_conditions(summary):
    """Where eta <= |delta f| the Fig. 3 offset claim fails; where the clamp formula leaves
    (almost) no Fig. 8 offset the "small offset" claim fails, and conversely."""
    for v in summary['robustness']['variants']:
        if not v['analytic']['fig3_eta_exceeds_delta_f']:
            assert v['claims']['fig3_offset']['verdict'] == 'no', v['param']
        offset = abs(v['analytic']['fig8_clamp_offset_ft'])
        if offset < 0.05:
            assert v['claims']['fig8_offset']['verdict'] == 'no', (v['param'], v['factor'])
        elif 0.06 < offset < 0.9:
            assert v['claims']['fig8_offset']['verdict'] == 'yes', (v['param'], v['factor'])


@pytest.mark.pure
def test_beyond_section_states_seeds_windows_and_the_20_hz_trade_off():
    """Every beyond-the-paper row carries its settled count out of the seeds, and the 20 Hz
    low-chatter line puts the late p2p beside the propeller std with the paired fraction."""
    b = {'seeds': 4, 'window_s': 120.0,
         'thruster_lag': {'paper_tau_0.2': dict(
             runs=4, late_window_s=10.0, settled_all=False, settled_fraction=0.75,
             settling_max_s=float('inf'), late_p2p_max_ft=0.3, late_p2p_mean_ft=0.2,
             late_p2p_sd_ft=0.05, late_rpm_std_mean=800.0, late_rpm_std_sd=20.0)}}
    c = dict(b['thruster_lag']['paper_tau_0.2'], settled_all=True, settled_fraction=1.0,
             settling_max_s=6.0)
    b['chatter'] = {'paper': c, 'low_chatter': dict(c, late_rpm_std_mean=400.0)}
    text = paper_docs.render_beyond({'beyond_the_paper': b})
    assert "paper's law, τ = 0.2 s (the reference) | 3/4 |" in text
    assert '| 4/4, worst 6.00 s | 0.200 ± 0.050 (worst 0.300) | 400 ± 20 |' in text
    assert '20 Hz' not in text                                  # absent from this summary
    b['chatter_20hz'] = {'seeds': 4, 'window_s': 120.0, 'late_window_s': 10.0, 'paper': c,
                         'low_chatter': dict(c, late_p2p_mean_ft=0.22),
                         'late_p2p_ratio': 1.1, 'late_rpm_std_ratio': 0.61,
                         'late_p2p_worse_fraction': 0.75}
    text = paper_docs.render_beyond({'beyond_the_paper': b})
    assert '= 0.61x, late p2p 0.220 ± 0.050 (worst 0.300) vs 0.200' in text
    assert '= 1.10x; low-chatter has the larger late p2p in 75% of the paired seeds' in text


@pytest.mark.pure
def test_missing_markers_are_one_clear_error():
    with pytest.raises(ValueError, match='markers of section'):
        paper_docs.rewrite('no markers here', {}, ('claims',))


@pytest.mark.graph
def test_main_refuses_a_summary_without_claims(tmp_path, capsys):
    bad = tmp_path / 'summary.json'
    bad.write_text(json.dumps({'cases': {}}))
    assert paper_docs.main([str(bad)]) == 2
    assert 'has no claims' in capsys.readouterr().err
    bad.write_text('{not json')
    assert paper_docs.main([str(bad)]) == 2
