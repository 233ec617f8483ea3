"""Cost of the managed-node machinery per control cycle, measured side by side.

(1) ``publish()`` of a JointState through a plain rclpy Publisher and through a
LifecyclePublisher (what the estimator and controller use), interleaved in blocks, and
(2) the controller's per-cycle state-change bookkeeping (:class:`StateChanges`: two condition
updates and one value, no state changing). Run::

    .venv/bin/python benchmarks/bench_lifecycle.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import rclpy
from rclpy.context import Context
from rclpy.lifecycle import LifecycleNode
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from auv_msgs_util.state_changes import StateChanges

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only


def run(quick: bool = False) -> dict:
    """Measure and return the per-call costs [µs] and a printable table."""
    n, blocks = (5_000, 3) if quick else (20_000, 5)
    ctx = Context()
    rclpy.init(context=ctx)
    node = LifecycleNode('bench_lifecycle', context=ctx)
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {'plain': node.create_publisher(JointState, '/bench_lifecycle/plain', qos),
                'lifecycle': node.create_lifecycle_publisher(JointState,
                                                             '/bench_lifecycle/managed', qos)}
        node.trigger_configure()
        node.trigger_activate()
        msg = JointState(name=['propeller'], velocity=[1.0])
        best = {k: float('inf') for k in pubs}
        for _ in range(blocks):
            for name, pub in pubs.items():
                t0 = time.perf_counter()
                for _ in range(n):
                    pub.publish(msg)
                best[name] = min(best[name], (time.perf_counter() - t0) / n * 1e6)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    changes = StateChanges()
    cycles = 10 * n
    t0 = time.perf_counter()
    for _ in range(cycles):
        changes.update('failsafe', False)
        changes.update('saturated', False)
        changes.value_changed('setpoint', -2.0)
    bookkeeping = (time.perf_counter() - t0) / cycles * 1e6
    result = {'publish_plain_us': best['plain'], 'publish_lifecycle_us': best['lifecycle'],
              'lifecycle_over_plain': best['lifecycle'] / best['plain'],
              'state_changes_per_cycle_us': bookkeeping}
    result['table'] = (
        f"publish JointState: plain {best['plain']:.2f} us, lifecycle {best['lifecycle']:.2f} "
        f"us ({result['lifecycle_over_plain']:.2f}x; best of {blocks} x {n})\n"
        f'state-change bookkeeping per control cycle: {bookkeeping:.2f} us')
    return result


if __name__ == '__main__':
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    print(run(ap.parse_args().quick)['table'])
