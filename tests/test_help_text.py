"""The plain text of a reST docstring that ``--help`` prints (auv_msgs_util.help_text)."""

from __future__ import annotations

import pytest

from auv_msgs_util.help_text import plain_text

pytestmark = pytest.mark.pure


@pytest.mark.parametrize('rst, text', [
    ('publishes ``/range_estimate`` at ``control_rate_hz``',
     'publishes /range_estimate at control_rate_hz'),
    ('see :func:`~auv_sonar_servo.lag_compensation.predict_state`', 'see predict_state'),
    ('see :mod:`auv_sonar_servo.return_counts`', 'see auv_sonar_servo.return_counts'),
    ('see :py:class:`rclpy.node.Node`', 'see rclpy.node.Node'),
    ('see :doc:`the failure table <failure_behaviour>`', 'see the failure table'),
    ('REP-117 (`REP 117 <https://ros.org/reps/rep-0117.html>`_)',
     'REP-117 (REP 117 (https://ros.org/reps/rep-0117.html))'),
    ('the `default role` here', 'the default role here'),
    ('Example::\n\n    ros2 run x y', 'Example:\n\n    ros2 run x y'),
    ('``a`` and ``b``, a ``multi\nline`` literal', 'a and b, a multi\nline literal'),
    ("no markup: it's 0.2 s, [0, 1]", "no markup: it's 0.2 s, [0, 1]"),
])
def test_plain_text_drops_inline_markup(rst, text):
    assert plain_text(rst) == text
