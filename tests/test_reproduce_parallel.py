"""``auv-servo reproduce`` on several processes gives the summary of one process, and the
beyond-the-paper runs that keep only the histories they use (through the compiled loop where
it runs them) give the numbers of full histories on the numpy path, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from auv_plant_sim.paper import beyond
from auv_plant_sim.paper.parallel import TaskPool, resolve_jobs
from auv_plant_sim.paper.reproduce import reproduce
from auv_plant_sim.sim.engine import simulate

#: The timing fields of the ensemble section (the only ones that may differ between runs).
TIMING = ('wall_time_s', 'cpu_time_s', 'load_average_1min')


def _bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


#: Runs of the numpy path compared too (the others: every run the compiled loop runs):
#: histories at the plant rate, d_hat, and n held at a 20 Hz control rate.
NUMPY_RUNS = ('observer_no_integral', 'chatter_20hz_low_chatter')


@pytest.mark.pure
def test_kept_histories_equal_the_full_numpy_histories():
    # the beyond-the-paper runs, 2 seeds x 6 s, against record=True on the numpy path
    runs = beyond.plan(2, 6.0)
    compiled = [k for k, (sc, _, record, _) in runs.items()
                if beyond.numpy_reason(sc, record) is None]
    assert len(compiled) == 7      # current_step_paper_integral too (its current event)
    for key in compiled + list(NUMPY_RUNS):
        sc, shape, record, seed = runs[key]
        fast = beyond.run(sc, shape, record, seed)
        full = simulate(sc, shape, seed=seed, engine='numpy')
        assert fast.every == {}
        for name in record:
            assert _bits(getattr(fast, name), getattr(full, name)), (key, name)
        assert _bits(fast.t, full.t), key
    # the 20 Hz pair keeps n at its control rate: expanded to every plant tick
    assert runs['chatter_20hz_paper'][0].control_div == 5


@pytest.mark.pure
def test_the_lag_and_chatter_ensembles_differ_by_seed():
    # so the comparisons below see distinct runs, not one run repeated
    sc, shape, record, seed = beyond.plan(3, 6.0)['paper_tau_0.2']
    x = beyond.run(sc, shape, record, seed).x
    assert len({float(v) for v in x[-1]}) == 3


@pytest.mark.process
def test_evidence_on_two_processes_equals_one_process():
    one, one_res = beyond.evidence(2, window_s=4.0)
    with TaskPool(2) as pool:
        two, two_res = beyond.evidence(2, window_s=4.0, pool=pool)
        assert pool.worker_cpu_s > 0.0          # the runs were computed in the pool
    assert two == one
    assert list(two) == list(one) and list(two['thruster_lag']) == list(one['thruster_lag'])
    assert two_res.keys() == one_res.keys()
    for key in one_res:
        assert _bits(two_res[key].x, one_res[key].x), key


@pytest.mark.process
def test_reproduce_summary_does_not_depend_on_the_jobs(tmp_path):
    kw = dict(progress=False, plots=False, seeds=2, window_s=30.0, robust_seeds=1,
              robust_window_s=30.0)
    one = reproduce(tmp_path / 'one', jobs=1, **kw)
    two = reproduce(tmp_path / 'two', jobs=2, **kw)
    for s in (one, two):
        assert all(k in s['ensemble'] for k in TIMING)
        for k in TIMING:
            del s['ensemble'][k]
    assert two == one
    assert (tmp_path / 'two' / 'summary.json').read_text().count('"holds_fraction"') > 0


@pytest.mark.pure
@pytest.mark.parametrize('jobs', [-1, 1.5, True])
def test_bad_jobs_is_refused_naming_the_option(jobs):
    with pytest.raises(ValueError, match=r'^--jobs = .* is not allowed'):
        resolve_jobs(jobs)


@pytest.mark.pure
def test_default_jobs_is_one_per_usable_core():
    import os
    assert resolve_jobs(0) == resolve_jobs(None) == len(os.sched_getaffinity(0))
    assert resolve_jobs(3) == 3
