"""One user-error type: bad input is one line and exit 2, anything else a bug with traceback."""

from __future__ import annotations

import pytest

from auv_msgs_util.errors import UserError
from auv_msgs_util.node_main import run_node
from auv_plant_sim import cli
from auv_plant_sim.paper import reproduce


def _raiser(exc: BaseException):
    def run(args):
        raise exc
    return run


@pytest.mark.pure
@pytest.mark.parametrize('exc,line', [
    (UserError('phi = -1 is not allowed: must be > 0 (m/s)\ndetail'),
     'auv-servo: error: phi = -1 is not allowed: must be > 0 (m/s)'),
    (FileNotFoundError(2, 'No such file or directory', 'nope.yaml'),
     'auv-servo: error: nope.yaml: No such file or directory'),
])
def test_cli_reports_bad_input_in_one_line(monkeypatch, capsys, exc, line):
    monkeypatch.setattr(reproduce, 'run', _raiser(exc))
    assert cli.main(['reproduce']) == 2
    assert capsys.readouterr().err.strip().splitlines() == [line]


@pytest.mark.pure
@pytest.mark.parametrize('bug', [ValueError('a core bug'), KeyError('k'),
                                 OSError('socket closed'), ZeroDivisionError()])
def test_cli_lets_a_bug_show_its_traceback(monkeypatch, bug):
    monkeypatch.setattr(reproduce, 'run', _raiser(bug))
    with pytest.raises(type(bug)):
        cli.main(['reproduce'])


@pytest.mark.pure
def test_cli_user_error_is_the_shared_type():
    assert cli.UserError is UserError and issubclass(UserError, ValueError)


@pytest.mark.graph
def test_node_main_bad_parameter_is_exit_2_and_a_bug_propagates(capfd):
    def bad():
        raise UserError('phi = -1 is not allowed: must be > 0 (m/s)')

    assert run_node(bad, 'demo_node', []) == 2
    assert capfd.readouterr().err.strip() == \
        'demo_node: error: phi = -1 is not allowed: must be > 0 (m/s)'

    def bug():
        raise ValueError('an internal bug')

    with pytest.raises(ValueError, match='internal bug'):
        run_node(bug, 'demo_node', [])


@pytest.mark.pure
@pytest.mark.parametrize('rate', [30.0, 200.0, 300.0])
def test_a_rate_that_does_not_divide_the_plant_rate_is_refused_by_one_rule(rate):
    # the scenario and the plant node share require_divider: the same words for both
    from auv_msgs_util.validation import require_divider
    from auv_plant_sim.scenario.model import Scenario
    line = f'sonar_rate_hz = {rate} is not allowed: must divide plant_rate_hz = 100.0 (Hz)'
    with pytest.raises(UserError) as scenario_error:
        Scenario(sonar_rate_hz=rate)
    assert str(scenario_error.value) == line
    with pytest.raises(UserError) as node_error:
        require_divider('sonar_rate_hz', rate, 'plant_rate_hz', 100.0)
    assert str(node_error.value) == line
    sc = Scenario(sonar_rate_hz=25.0, control_rate_hz=10.0)
    assert (sc.sonar_div, sc.control_div) == (4, 10)
