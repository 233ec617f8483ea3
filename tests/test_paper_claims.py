"""The paper's claims judged over seed ensembles (auv_plant_sim.paper.claims, paper_judge).

A reduced ensemble (8 seeds x 120 s per noisy case, the size ``auv-servo reproduce --seeds 8
--window 120`` runs) keeps the suite fast; the claims asserted here hold at that size. The
thresholds are the paper's wording (in ``paper_claims.CLAIMS``) and the analytic conditions,
never the numbers of one run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_plant_sim.paper.units import FT_TO_M
from auv_plant_sim import cli
from auv_plant_sim.analysis.linear import critical_tau
from auv_plant_sim.paper.claims import (CLAIMS, NO_FRACTION, YES_FRACTION, clamp_offset,
                                        clamp_threshold, drag_mismatch, verdict)
from auv_plant_sim.paper.ensemble import run_ensemble
from auv_plant_sim.paper.judge import judge, stability_story
from auv_plant_sim.paper.robustness import fragility, variant_cases
from auv_plant_sim.paper.cases import PAPER_CASES, run_case
from auv_plant_sim.paper.reproduce import reproduce

pytestmark = [pytest.mark.pure, pytest.mark.evidence]

FT = FT_TO_M
SEEDS, WINDOW_S = 8, 120.0
#: The claims that hold over the reduced ensemble (the paper and the model agree).
AGREE = ('fig3_offset', 'fig3_removes', 'fig3_faster', 'fig4_sigma', 'windup', 'fig5_position',
         'fig5_propeller', 'fig6_tau_0.2', 'fig6_tau_0.5', 'fig8_offset', 'fig9_stable',
         'fig10_unstable')
DETERMINISTIC = ('fig3_integral', 'fig3_no_integral', 'fig8_slow_controller')


@pytest.fixture(scope='module')
def judged():
    return judge(PAPER_CASES, seeds=SEEDS, window_s=WINDOW_S, robust_seeds=0, stability=False)


@pytest.fixture(scope='module')
def claims(judged):
    return {c['key']: c for c in judged['claims']}


def test_every_claim_has_an_entry_with_the_required_fields(judged):
    assert [c['key'] for c in judged['claims']] == [cl.key for cl in CLAIMS]
    for c in judged['claims']:
        for field in ('claim', 'figure', 'seeds', 'window_s', 'holds_fraction', 'verdict',
                      'stats'):
            assert field in c
        assert c['window_s'] == WINDOW_S
        noisy = any(PAPER_CASES[n].sonar.noise_model != 'none' for n in c['cases'])
        assert c['seeds'] == (SEEDS if noisy else 1)
        assert c['verdict'] == verdict(c['holds_fraction'])
        for stat in c['stats'].values():
            assert stat['n'] == c['seeds']
            if stat['n_finite'] > 1:
                assert stat['sd'] >= 0.0


def test_verdict_thresholds():
    assert verdict(1.0) == verdict(YES_FRACTION) == 'yes'
    assert verdict(0.0) == verdict(NO_FRACTION) == 'no'
    assert verdict(0.5) == 'partly'


@pytest.mark.parametrize('key', AGREE)
def test_claim_holds_over_the_ensemble(claims, key):
    assert claims[key]['verdict'] == 'yes', claims[key]


def test_noise_claims_use_per_seed_statistics(claims):
    c = claims['fig5_propeller']['stats']
    low, high = c['fig5_noise_0.2.late_rpm_std'], c['fig5_noise_0.5.late_rpm_std']
    assert low['n'] == high['n'] == SEEDS
    assert high['mean'] - high['sd'] > low['mean'] + low['sd']       # separated by > 1 sd


def test_tau_1_is_a_decaying_oscillation_not_an_instability(claims):
    """The paper's "tau = 1.0 s is unstable" is not what the model does: the linearised
    critical tau with the fast filter is above 1.0 s, and over the ensemble the oscillation
    shrinks (decay ratio < 1) in most seeds, so the claim holds in few of them."""
    tau_c = critical_tau(PAPER_CASES['fig6_tau_1.0'])
    assert tau_c > 1.0
    c = claims['fig6_tau_1.0']
    assert c['holds_fraction'] < 0.5 and c['verdict'] != 'yes'
    assert c['stats']['fig6_tau_1.0.decay_ratio']['mean'] < 1.0


def test_analytic_conditions_of_fig3_and_fig8():
    f3, f8 = PAPER_CASES['fig3_no_integral'], PAPER_CASES['fig8_slow_controller']
    c = f3.controller
    assert float(c.eta) > abs(drag_mismatch(f3))                    # eta = 1 > 0.80 ft/s^2
    assert clamp_offset(f3) == pytest.approx(-float(c.phi) * drag_mismatch(f3)
                                             / (float(c.eta) * float(c.lambda1)))
    assert float(f8.controller.z_limit) < clamp_threshold(f8)     # the clamp binds in Fig. 8
    assert clamp_offset(PAPER_CASES['fig3_integral']) == 0.0       # it does not in Fig. 3
    assert clamp_offset(f8) < 0.0


@pytest.fixture(scope='module')
def deterministic_variants():
    base = {n: PAPER_CASES[n] for n in DETERMINISTIC}
    todo = {}
    for param, f in (('eta', 0.5), ('eta', 1.5), ('z_limit', 1.5)):
        for name, sc in variant_cases(base, param, f).items():
            todo[f'{param}x{f}:{name}'] = sc
    todo.update({f'base:{n}': sc for n, sc in base.items()})
    return todo, run_ensemble(todo, [1], WINDOW_S)


def test_fig8_offset_is_the_clamp_formula_and_vanishes_when_the_clamp_stops_binding(
        deterministic_variants):
    cases, ens = deterministic_variants
    for variant in ('base', 'etax1.5', 'z_limitx1.5'):
        key = f'{variant}:fig8_slow_controller'
        measured = float(ens[key]['final_error_ft'][0])
        assert measured == pytest.approx(clamp_offset(cases[key]) / FT, abs=0.01)
    assert abs(float(ens['base:fig8_slow_controller']['final_error_ft'][0])) > 0.05
    for variant in ('etax1.5', 'z_limitx1.5'):      # the "small offset" claim then fails
        assert abs(float(ens[f'{variant}:fig8_slow_controller']['final_error_ft'][0])) < 0.05


def test_fig3_needs_eta_above_the_drag_mismatch(deterministic_variants):
    cases, ens = deterministic_variants
    weak = cases['etax0.5:fig3_no_integral']
    assert float(weak.controller.eta) < abs(drag_mismatch(weak))
    no_int = float(ens['etax0.5:fig3_no_integral']['final_error_ft'][0])
    # no equilibrium: the current pushes it back beyond half the step, far past the formula
    assert no_int < -5.0 and no_int < 3 * clamp_offset(weak) / FT
    integral = float(ens['etax0.5:fig3_integral']['final_error_ft'][0])
    assert abs(integral) > 0.02 * 10.0                              # stalls outside the band
    assert abs(float(ens['base:fig3_integral']['final_error_ft'][0])) < 0.02 * 10.0


def test_stability_story_limit_cycle_at_1_5_s_and_decay_at_1_0_s():
    s = stability_story(PAPER_CASES['fig6_tau_1.0'], duration_s=240.0)
    assert s['critical_tau_perfect_state_s'] < 1.0 < s['critical_tau_fast_filter_s'] < 1.5
    t10 = s['runs']['tau_1.0_fast_filter']['window_p2p_ft']
    assert t10[-1] < 0.5 * t10[2]                                    # decays
    t15 = s['runs']['tau_1.5_fast_filter']
    assert math.isfinite(t15['late_p2p_max_ft'])
    assert t15['late_p2p_max_ft'] < 1.2 * t15['late_p2p_min_ft']      # bounded, not growing
    assert t15['late_p2p_min_ft'] > 1.0                               # and not decaying
    perfect = s['runs']['tau_1.0_perfect_state']
    assert perfect['late_p2p_min_ft'] > 0.5                           # perfect state: a cycle


@pytest.mark.parametrize('option, value', [('--seeds', '0'), ('--window', '10'),
                                           ('--robust-seeds', '99'), ('--robust-window', 'nan')])
def test_cli_bad_ensemble_option_exits_2_with_one_line(tmp_path, capsys, option, value):
    out = tmp_path / 'x'
    assert cli.main(['reproduce', '--out', str(out), option, value]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option in err
    assert not out.exists()


def test_fragility_lists_the_variants_that_change_a_verdict():
    claims = [{'key': 'a', 'verdict': 'yes'}, {'key': 'b', 'verdict': 'no'}]
    robust = {'variants': [
        {'param': 'eta', 'factor': 0.5, 'claims': {'a': {'verdict': 'no'}, 'b': {'verdict': 'no'}}},
        {'param': 'R', 'factor': 1.5, 'claims': {'a': {'verdict': 'yes'},
                                                 'b': {'verdict': 'partly'}}}]}
    assert fragility(claims, robust) == {'a': ['eta x 0.5: no'], 'b': ['R x 1.5: partly']}


def test_rate_variants_keep_the_rates_on_plant_ticks():
    sc = PAPER_CASES['fig9_fast_kf']
    for param in ('control_rate', 'plant_rate'):
        for f in (0.5, 1.5):
            v = variant_cases({'fig9_fast_kf': sc}, param, f)['fig9_fast_kf']
            for rate in (v.sonar_rate_hz, v.control_rate_hz, v.truth_rate_hz):
                ratio = v.plant_rate_hz / rate
                assert abs(ratio - round(ratio)) < 1e-9
            if param == 'control_rate':
                assert v.control_rate_hz == f * sc.control_rate_hz
            else:
                assert v.plant_rate_hz == f * sc.plant_rate_hz


def test_windup_case_winds_up_settles_later_and_has_its_figure(tmp_path):
    doc = reproduce(tmp_path, cases=['fig3_integral', 'fig3_windup'], progress=False)
    data = (tmp_path / 'fig3_windup.png').read_bytes()
    assert data.startswith(b'\x89PNG') and len(data) > 10_000
    assert 'claims' not in doc                      # a subset of cases: pictures only
    on, off = doc['cases']['fig3_integral'], doc['cases']['fig3_windup']
    assert on['settling_time_s'] is not None
    assert off['settling_time_s'] is None or off['settling_time_s'] > on['settling_time_s']
    clamp = float(PAPER_CASES['fig3_integral'].controller.z_limit)
    z = run_case('fig3_windup').z
    assert np.min(z) < -2 * clamp                   # the open integrator winds far past it
