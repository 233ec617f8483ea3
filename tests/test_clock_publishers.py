"""A node on sim time says so when more than one node publishes its /clock.

Before, a second /clock publisher (a second plant started without ``publish_clock:=false``)
made the estimators flap between STALE and tracking and failed the controller safe, and no log
line or diagnostic said why. Now every managed node polls the publishers of its clock topic
(``node_clock.watch_clock``, rule in ``auv_msgs_util.clock_watch``): one WARN naming them
per change of their set, an INFO when one is left, and the warning on its /diagnostics.
"""

from __future__ import annotations

from typing import Callable

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from auv_msgs_util.clock_watch import INFO, WARN, ClockWatch, clock_publishers_warning
from lifecycle_harness import log_lines

#: Spin iterations a graph test waits at most (each at most 0.1 s; a poll every 1 s).
MAX_SPINS = 60
_CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


# -- the rule -----------------------------------------------------------------------------------
@pytest.mark.pure
def test_watch_warns_once_per_change_of_the_set_naming_every_publisher():
    watch = ClockWatch('/clock')
    assert watch.update(['/plant_sim']) is None                 # one: all is well
    said = watch.update(['/sim2/plant_sim', '/plant_sim'])
    assert said is not None and said[0] == WARN
    assert said[1].startswith('2 publishers on /clock: /plant_sim, /sim2/plant_sim; ')
    assert 'publish_clock:=false' in said[1] and '\n' not in said[1]
    assert watch.update(['/plant_sim', '/sim2/plant_sim']) is None      # same set: quiet
    said = watch.update(['/plant_sim', '/sim2/plant_sim', '/player'])   # a third one
    assert said is not None and said[0] == WARN and said[1].startswith('3 publishers')
    assert watch.update(['/plant_sim']) == (INFO, '/clock: one publisher again: /plant_sim')
    assert watch.warning is None and watch.update(['/plant_sim']) is None


@pytest.mark.pure
def test_watch_is_quiet_for_none_or_one_and_while_not_listening():
    watch = ClockWatch('/sim/clock')
    assert watch.update([]) is None and watch.update(['/a']) is None
    assert watch.update(['/a', '/b'], listening=False) is None       # its time is set directly
    assert watch.warning is None
    said = watch.update(['/a', '/b'])
    assert said is not None and '/sim/clock' in said[1]
    assert watch.update([]) == (INFO, '/sim/clock: no publisher')
    assert clock_publishers_warning(['/a', '/a']).startswith('2 publishers on /clock: /a (x2);')


@pytest.mark.pure
def test_a_publisher_not_yet_named_is_held_back_one_poll():
    watch = ClockWatch()
    unnamed = '_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_'
    assert watch.update(['/plant_sim', unnamed]) is None        # just discovered: wait
    said = watch.update(['/plant_sim', '/sim2/plant_sim'])      # named by the next poll
    assert said is not None and said[1].startswith('2 publishers on /clock: /plant_sim, '
                                                   '/sim2/plant_sim;')
    watch = ClockWatch()
    assert watch.update(['/plant_sim', unnamed]) is None
    said = watch.update(['/plant_sim', unnamed])                # still unnamed: say so
    assert said is not None and '(unnamed node), /plant_sim;' in said[1]


# -- the nodes ----------------------------------------------------------------------------------
def _sim_time_nodes(context, cli_args: list[str] | None = None) -> list[Node]:
    from auv_sonar_servo.range_estimator_node import RangeEstimatorNode
    from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode
    kw = dict(context=context, parameter_overrides=[Parameter('use_sim_time', value=True)],
              cli_args=cli_args)
    return [SlidingModeControllerNode(**kw), RangeEstimatorNode(**kw)]


def _clock_publisher(context, name: str, namespace: str = '', topic: str = '/clock') -> Node:
    node = Node(name, namespace=namespace, context=context)
    node.create_publisher(Clock, topic, _CLOCK_QOS)
    return node


class _Spinner:
    """One executor over the nodes; collects the console log lines of the watched loggers."""

    def __init__(self, context, nodes: list[Node], capfd) -> None:
        self.executor = SingleThreadedExecutor(context=context)
        for n in nodes:
            self.executor.add_node(n)
        self.capfd = capfd
        self.err = ''

    def lines(self, logger: str) -> list[tuple[str, str]]:
        return log_lines(self.err, logger)

    def spin(self, until: Callable[[], bool] = lambda: False, spins: int = MAX_SPINS) -> bool:
        """Spin at most ``spins`` times (0.1 s each at most) until ``until()``; its value."""
        for _ in range(spins):
            self.executor.spin_once(timeout_sec=0.1)
            self.err += self.capfd.readouterr().err
            if until():
                return True
        return until()


def _clock_lines(lines: list[tuple[str, str]], topic: str = '/clock') -> list[tuple[str, str]]:
    return [(level, msg) for level, msg in lines if f'on {topic}:' in msg
            or msg.startswith(f'{topic}: ')]


def _diagnostics(node) -> DiagnosticStatus:
    sent: list = []
    node.diag_pub.publish = sent.append
    node.publish_diagnostics()
    return sent[-1].status[0]


@pytest.mark.graph
def test_two_clock_publishers_are_named_once_in_the_log_and_on_diagnostics(context, capfd):
    watched = _sim_time_nodes(context)
    others = [_clock_publisher(context, 'plant_sim'),
              _clock_publisher(context, 'plant_sim', namespace='/sim2')]
    spinner = _Spinner(context, watched + others, capfd)
    try:
        loggers = ('sliding_mode_controller', 'range_estimator')
        assert spinner.spin(lambda: all(_clock_lines(spinner.lines(n)) for n in loggers)), \
            spinner.err[-2000:]
        spinner.spin(spins=25)              # more polls of the same set: nothing more said
        for name in loggers:
            said = _clock_lines(spinner.lines(name))
            assert [level for level, _ in said] == ['WARN'], said
            assert said[0][1].startswith('2 publishers on /clock: /plant_sim, /sim2/plant_sim')
        for node in watched:
            status = _diagnostics(node)
            values = {kv.key: kv.value for kv in status.values}
            assert values['clock_publishers'] == '/plant_sim, /sim2/plant_sim'
            assert status.level >= DiagnosticStatus.WARN
            assert '2 publishers on /clock: /plant_sim, /sim2/plant_sim' in status.message
    finally:
        spinner.executor.shutdown()
        for node in watched + others:
            node.destroy_node()


@pytest.mark.graph
def test_one_clock_publisher_says_nothing_until_a_second_one_comes_and_goes(context, capfd):
    ctl = _sim_time_nodes(context)[0]
    first = _clock_publisher(context, 'plant_sim')
    spinner = _Spinner(context, [ctl, first], capfd)
    second = None
    try:
        spinner.spin(spins=25)              # about two polls of one publisher
        assert _clock_lines(spinner.lines('sliding_mode_controller')) == []
        assert 'clock_publishers' not in {kv.key for kv in _diagnostics(ctl).values}
        second = _clock_publisher(context, 'player')
        assert spinner.spin(lambda: _clock_lines(spinner.lines('sliding_mode_controller')))
        second.destroy_node()
        second = None
        assert spinner.spin(lambda: len(_clock_lines(spinner.lines('sliding_mode_controller')))
                            == 2)
        said = _clock_lines(spinner.lines('sliding_mode_controller'))
        assert said[0][0] == 'WARN' and '/plant_sim, /player' in said[0][1]
        assert said[1] == ('INFO', '/clock: one publisher again: /plant_sim')
        assert 'clock_publishers' not in {kv.key for kv in _diagnostics(ctl).values}
    finally:
        spinner.executor.shutdown()
        for node in (ctl, first, second):
            if node is not None:
                node.destroy_node()


@pytest.mark.graph
def test_the_watch_follows_a_remapped_clock_topic(context, capfd):
    ctl = _sim_time_nodes(context, ['--ros-args', '-r', '/clock:=/sim/clock'])[0]
    others = [_clock_publisher(context, 'a'), _clock_publisher(context, 'b'),
              _clock_publisher(context, 'c', topic='/sim/clock'),
              _clock_publisher(context, 'd', topic='/sim/clock')]
    spinner = _Spinner(context, [ctl] + others, capfd)
    try:
        assert spinner.spin(lambda: _clock_lines(spinner.lines('sliding_mode_controller'),
                                                 '/sim/clock'))
        lines = spinner.lines('sliding_mode_controller')
        assert _clock_lines(lines, '/clock') == []      # /a and /b publish what it ignores
        said = _clock_lines(lines, '/sim/clock')
        assert len(said) == 1 and said[0][1].startswith('2 publishers on /sim/clock: /c, /d')
    finally:
        spinner.executor.shutdown()
        for node in [ctl] + others:
            node.destroy_node()


@pytest.mark.graph
def test_a_plant_on_sim_time_warns_too(context, capfd):
    """Every vehicle node gets the watch (it comes with ``declare_parameters``), the plant
    that follows /clock included: here it is one of the two publishers itself."""
    from auv_plant_sim.plant.node import PlantSimNode
    plant = PlantSimNode(context=context, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('publish_clock', value=True)])
    other = _clock_publisher(context, 'plant_sim', namespace='/sim2')
    spinner = _Spinner(context, [plant, other], capfd)
    try:
        # the plant's step timer takes most spin_once calls: bounded by far more of them
        assert spinner.spin(lambda: _clock_lines(spinner.lines('plant_sim')), spins=5000)
        said = _clock_lines(spinner.lines('plant_sim'))
        assert len(said) == 1 and said[0][0] == 'WARN'
        assert said[0][1].startswith('2 publishers on /clock: /plant_sim, /sim2/plant_sim')
    finally:
        spinner.executor.shutdown()
        plant.destroy_node()
        other.destroy_node()
