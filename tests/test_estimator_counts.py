"""One definition of the estimator's counts: ``auv-servo run``, ``analyze`` and ``reestimate``
count the same per-return statuses the same way.

The range estimator publishes one status per sonar return it takes in
(``range_estimator/return_status``, recorded in the bag); the counts are
:func:`auv_sonar_servo.return_counts.count_returns` of those statuses. ``run`` counts what its
node emitted, ``analyze`` the statuses in the bag, ``reestimate`` the statuses its own run of
the pipeline over the recorded returns gives: on a bag of ``run`` the three are the same numbers.
"""

from __future__ import annotations

import pytest

from auv_msgs_util.ros_domain import acquire_domain
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.analysis.series import load_series
from auv_plant_sim.analysis.reestimate import reestimate
from auv_plant_sim.graph.run import run_scenario
from scenario_helpers import estimator_node_values

#: The names every tool reports (auv_sonar_servo.return_counts.COUNT_NAMES).
NAMES = ('returns', 'accepted', 'initialized', 'reacquired', 'rejected', 'invalid',
         'uninitialized', 'foreign', 'out_of_order', 'flood', 'published')


@pytest.mark.pure
def test_count_returns_hand_worked_case():
    from auv_sonar_servo.estimator_pipeline import (ACCEPTED, FLOOD, FOREIGN, INITIALIZED,
                                                    INVALID, OUT_OF_ORDER, REACQUIRED,
                                                    REJECTED)
    from auv_sonar_servo.return_counts import COUNT_NAMES, count_returns, describe_counts
    assert COUNT_NAMES == NAMES
    # the first return initialises the filter, two pass the gate, an outlier, a +inf (no
    # return), a duplicate stamp, a flood, a foreign frame, another outlier, a re-acquire and
    # one more passing the gate; published: the estimate went out for 4 of them
    statuses = [INITIALIZED, ACCEPTED, ACCEPTED, REJECTED, INVALID, OUT_OF_ORDER, FLOOD,
                FOREIGN, REJECTED, REACQUIRED, ACCEPTED]
    published = [False, False, True, True, True, False, False, False, True, False, False]
    counts = count_returns(statuses, published)
    assert counts == {'returns': 11, 'accepted': 4, 'initialized': 1, 'reacquired': 1,
                      'rejected': 2, 'invalid': 1, 'uninitialized': 0, 'foreign': 1,
                      'out_of_order': 1, 'flood': 1, 'published': 4}
    # every return has exactly one status: the parts add up to the returns
    assert counts['returns'] == sum(counts[k] for k in (
        'accepted', 'reacquired', 'rejected', 'invalid', 'uninitialized', 'foreign',
        'out_of_order', 'flood'))
    assert count_returns([]) == dict.fromkeys(NAMES, 0)
    assert describe_counts(counts) == ('4/2/1 of 11 returns; re-acquired 1, foreign 1, '
                                       'out of order 1, flood 1, published 4')
    with pytest.raises(ValueError):
        count_returns([ACCEPTED, 42])
    with pytest.raises(ValueError):
        count_returns([ACCEPTED], [True, False])


def _pick(counts: dict) -> dict:
    return {k: counts.get(k) for k in NAMES}


@pytest.mark.graph
def test_run_analyze_and_reestimate_counts_agree(tmp_path):
    sc = load_scenario('paper_step')
    bag, again = tmp_path / 'bag', tmp_path / 're'
    # on a domain of its own, as auv-servo run: after some sequences of graph tests in this
    # process the shared test domain still lists an estimator's and a controller's endpoints
    # for a while, which the graph's foreign-publisher check refuses
    with acquire_domain() as lease:
        result = run_scenario(sc, duration_s=20.0, record_dir=bag, domain_id=lease.domain_id)
    run_counts = _pick(result.metrics['estimator_counts'])
    analyze_counts = _pick(load_series(bag, progress=False).estimator_counts)
    re_counts = _pick(reestimate(str(bag), str(again), estimator_node_values(sc)))
    assert run_counts == analyze_counts == re_counts
    assert 390 <= run_counts['returns'] <= 401        # 20 s of a 20 Hz sonar
    # the estimate is withheld until confirm_count returns confirm the first one
    assert run_counts['published'] == run_counts['returns'] - 9
    # the re-estimated bag carries its statuses too: analyze of it counts the same again
    assert _pick(load_series(again, progress=False).estimator_counts) == re_counts


@pytest.mark.graph
def test_the_run_table_names_the_fault_rules_counts_only_when_they_acted(context, capfd):
    # sonar_quality's estimator drops low-quality returns; paper_step has neither rule on
    from auv_plant_sim.graph.cli import _print_metrics
    for name, shown in (('sonar_quality', True), ('paper_step', False)):
        m = run_scenario(load_scenario(name).replace(duration_s=6.0), context=context).metrics
        m.update(wall_time_s=1.0, real_time_factor=6.0)
        _print_metrics(m)
        table = capfd.readouterr().out
        faults = m['estimator_faults']
        assert (faults['low_quality'] > 0) is shown and faults['multipath_suspected'] == 0
        rows = [r[len('sonar faults acted on'):].strip() for r in table.splitlines()
                if r.startswith('sonar faults acted on')]
        assert rows == ([f"low quality {faults['low_quality']} dropped, multipath 0 "
                         're-acquires refused'] if shown else []), table
