"""Test-process environment: an own ROS domain, localhost-only discovery, message definitions.

Every ROS test creates its own rclpy Context; this file makes sure no two test processes (or a
test process and a developer's graph) ever see each other: an explicit ``ROS_DOMAIN_ID`` is kept,
otherwise ``auv_msgs_util.ros_domain`` leases one that no other process on the machine uses,
held for the whole session (the processes a test starts inherit it).
"""

import os
import sys

import pytest

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')


@pytest.fixture
def context():
    """An rclpy Context of its own for one test, shut down after it."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)
