"""The arguments of ``auv-servo run`` (:mod:`auv_plant_sim.graph.cli` runs it).

Light: the standard library and light modules only (no rclpy, numpy or the simulation), so
``auv-servo --help`` builds this parser without importing the graph; the run's defaults shown in
the help live here (:mod:`auv_plant_sim.graph.graph` takes :data:`STALL_TIMEOUT_S` from here).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from auv_msgs_util.foxglove_channels import DEFAULT_MAX_RATE_HZ
from auv_msgs_util.ros_domain import MAX_DOMAIN_ID
from auv_plant_sim.scenario.files import available_scenarios

__all__ = ['DEFAULT_SCENARIO', 'DISCOVERY_WAIT_S', 'GRAPH_FAILURE_EXIT', 'STALL_TIMEOUT_S',
           'add_arguments']

DEFAULT_SCENARIO = 'paper_step'
#: Exit status of ``auv-servo run`` when the graph stalls or meets a foreign publisher.
GRAPH_FAILURE_EXIT = 3
#: Wall seconds the graph may wait for a message before the run fails as stalled
#: (:class:`auv_plant_sim.graph.graph.Graph`, ``--stall-timeout``).
STALL_TIMEOUT_S = 5.0
#: Wall seconds a run on a shared domain looks for foreign publishers before its first step
#: (``--discovery-wait``); it stops at the first one found.
DISCOVERY_WAIT_S = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo run``."""
    parser.add_argument('--scenario', default=DEFAULT_SCENARIO, metavar='NAME|FILE.yaml',
                        help='shipped scenario name or a scenario YAML file '
                             f'(default {DEFAULT_SCENARIO}; shipped: '
                             f'{", ".join(available_scenarios())})')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help="simulated seconds to run (default: the scenario's duration_s)")
    parser.add_argument('--out', type=Path, default=Path('out/run'), metavar='DIR',
                        help='output directory for metrics.json and the bag (default out/run)')
    parser.add_argument('--realtime', action='store_true',
                        help='run on the wall clock instead of as-fast-as-possible sim time')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help='rclpy executor: experimental EventsExecutor (default) or '
                             'SingleThreadedExecutor')
    parser.add_argument('--no-record', action='store_true',
                        help='do not record the graph topics to OUT/bag')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing recording in OUT/bag (default: refuse; '
                             'metrics.json is always replaced)')
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--visible', action='store_true',
                       help="run on this shell's ROS domain (ROS_DOMAIN_ID, default 0) and "
                            'discovery range, so ros2 topic echo can watch; refuses when '
                            "another process publishes the graph's topics there (default: a "
                            'private domain no other process uses, localhost discovery)')
    where.add_argument('--domain', default=None, metavar='N',
                       help=f'run on ROS domain N (0..{MAX_DOMAIN_ID}), visible like --visible')
    parser.add_argument('--discovery-wait', type=float, default=None, metavar='S',
                        help='with --visible or --domain: wall seconds to look for foreign '
                             "publishers of the graph's topics before the first step (default "
                             f'{DISCOVERY_WAIT_S:g}; the run fails at the first one found, '
                             'else starts when the wait is over; raise it on a loaded machine '
                             'or a network where discovery is slow; the run keeps checking '
                             'every simulated second)')
    parser.add_argument('--vehicles', type=int, default=None, metavar='N',
                        help="N vehicles in namespaces /auv1 ... /auvN in one graph on one "
                             "/clock, vehicle i with seed + i - 1 (default: the scenario's "
                             'vehicles key, 1 = no namespace)')
    parser.add_argument('--stall-timeout', type=float, default=STALL_TIMEOUT_S, metavar='S',
                        help='wall seconds the graph may wait for a message before the run '
                             f'fails as stalled (default {STALL_TIMEOUT_S:g})')
    parser.add_argument('--set', action='append', default=[], metavar='SECTION.FIELD=VALUE',
                        help='override a scenario field (repeatable), e.g. plant.tau=0.5, as '
                             'auv-servo sweep --grid does')
    parser.add_argument('--params-file', action='append', default=[], type=Path, metavar='FILE',
                        help='a ROS 2 parameter file (repeatable, a later one wins; --set wins '
                             'over all): its sliding_mode_controller and range_estimator '
                             'ros__parameters set the run\'s controller and estimator (other '
                             'nodes\' sections and use_sim_time are ignored), e.g. the '
                             'params/*.yaml of auv-servo tune')
    parser.add_argument('--foxglove', action='store_true',
                        help='serve the graph live over the Foxglove WebSocket protocol '
                             '(auv_msgs_util foxglove_bridge, in this process); with '
                             '--realtime to watch at the speed of the vehicle')
    parser.add_argument('--port', type=int, default=8765, metavar='P',
                        help='with --foxglove: TCP port (default 8765, 0 = any free port)')
    parser.add_argument('--host', default='127.0.0.1', metavar='ADDR',
                        help='with --foxglove: address to bind (default 127.0.0.1, this '
                             'machine only; another address is warned about)')
    parser.add_argument('--foxglove-max-rate', type=float, default=DEFAULT_MAX_RATE_HZ,
                        metavar='HZ',
                        help='with --foxglove: messages each channel forwards per second of '
                             f'wall time on average at most (default {DEFAULT_MAX_RATE_HZ:g}: '
                             'every message at real time; a faster-than-real-time run is '
                             'thinned for the live view only, the bag keeps all; 0 = every '
                             'message)')
