"""Play a rosbag2 MCAP bag back onto ROS 2 topics (``ros2 run auv_msgs_util play BAG``).

Messages are republished as raw CDR with their recorded timing (differences of log times,
divided by ``--rate``) and the QoS their original publishers offered. With ``--clock`` the
bag time is published on ``/clock`` (rosgraph_msgs/Clock, best effort, depth 1).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from auv_msgs_util.recorder import import_message_type
from auv_msgs_util.rosbag2_mcap import (BagError, BagMessage, BagReader, open_bag,
                                        qos_dict_to_ints, qos_profiles_from_yaml)
from auv_msgs_util.stop_signals import EXIT_USAGE, StopSignals

__all__ = ['BagPlayer', 'main', 'offered_qos_to_profile']

_INFINITE_NS = 2**63 - 1
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)


def offered_qos_to_profile(qos_yaml: str, depth: int = 1000) -> QoSProfile:
    """QoS to offer on playback from a recorded ``offered_qos_profiles`` string.

    Like rosbag2: if all recorded publishers agree on reliability, durability and
    liveliness, offer that (with keep-last ``depth``); otherwise, or if unknown, offer
    reliable/volatile. Finite deadline, lifespan and lease durations are kept.
    """
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
    dcts = [qos_dict_to_ints(d) for d in qos_profiles_from_yaml(qos_yaml)]
    if not dcts:
        return profile
    keys = ('reliability', 'durability', 'liveliness', 'deadline', 'liveliness_lease_duration')
    ref = dcts[0]
    if any(any(d[k] != ref[k] for k in keys) for d in dcts[1:]):
        return profile
    if ref['reliability'] in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        profile.reliability = ReliabilityPolicy(ref['reliability'])
    if ref['durability'] in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
        profile.durability = DurabilityPolicy(ref['durability'])
    if ref['liveliness'] in (LivelinessPolicy.AUTOMATIC, LivelinessPolicy.MANUAL_BY_TOPIC):
        profile.liveliness = LivelinessPolicy(ref['liveliness'])
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        ns = ref[key]
        if 0 < ns < _INFINITE_NS:
            setattr(profile, key, Duration(nanoseconds=ns))
    return profile


class BagPlayer(Node):
    """Node that republishes a bag's messages.

    Parameters
    ----------
    bag
        Bag folder or ``.mcap`` file; validated completely on construction.
    rate
        Playback speed factor (2.0 = twice as fast); ``None`` or ``inf`` = as fast as
        possible.
    loop
        Restart at the end (until :meth:`stop`).
    topics
        Only these topics (all when ``None``).
    clock
        Publish bag time on ``/clock``.
    clock_rate_hz
        ``/clock`` publication rate between messages [Hz].
    node_name, context
        ROS node name and rclpy context.
    queue_depth
        Keep-last depth of the publishers.

    Raises
    ------
    BagError
        Missing, truncated, corrupted or non-MCAP bag, or message types not installed.
    """

    def __init__(self, bag: str, *, rate: float | None = 1.0, loop: bool = False,
                 topics: Iterable[str] | None = None, clock: bool = False,
                 clock_rate_hz: float = 100.0, node_name: str = 'bag_player',
                 context: Context | None = None, queue_depth: int = 1000,
                 reader: BagReader | None = None, **node_kwargs: Any) -> None:
        if rate is not None and not rate > 0:
            raise BagError(f'playback rate must be > 0, got {rate}')
        if clock_rate_hz <= 0:
            raise BagError(f'clock rate must be > 0 Hz, got {clock_rate_hz}')
        reader = open_bag(bag) if reader is None else reader
        info = reader.info
        wanted = set(topics) if topics is not None else None
        if wanted is not None:
            missing = sorted(wanted - set(info.topics))
            if missing:
                raise BagError(f'topics not in the bag: {", ".join(missing)}')
        self.messages: list[BagMessage] = list(reader.messages(wanted))  # the one data read
        types = {name: import_message_type(t.type_name) for name, t in info.topics.items()
                 if wanted is None or name in wanted}
        super().__init__(node_name, context=context, **node_kwargs)
        self.rate = None if rate is None or rate == float('inf') else float(rate)
        self.loop = loop
        self.clock_period_s = 1.0 / clock_rate_hz
        self.published = 0
        self._stop_requested = False
        self._bag_pubs = {
            name: self.create_publisher(types[name], name,
                                        offered_qos_to_profile(
                                            info.topics[name].offered_qos_profiles,
                                            queue_depth))
            for name in types}
        self._clock_pub = self.create_publisher(Clock, '/clock', CLOCK_QOS) if clock else None

    def topic_publishers(self) -> dict[str, Any]:
        """Topic -> rclpy publisher."""
        return dict(self._bag_pubs)

    def stop(self) -> None:
        """Ask :meth:`play` to return after the current message."""
        self._stop_requested = True

    def _publish_clock(self, bag_ns: int) -> None:
        if self._clock_pub is not None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
            self._clock_pub.publish(msg)

    def _wait_until(self, wall_target: float, wall0: float, bag0: int,
                    should_stop: Callable[[], bool]) -> None:
        while not should_stop():
            now = time.monotonic()
            remaining = wall_target - now
            if remaining <= 0:
                return
            if self._clock_pub is not None:
                self._publish_clock(bag0 + int((now - wall0) * 1e9 * (self.rate or 1.0)))
                time.sleep(min(remaining, self.clock_period_s))
            else:
                time.sleep(min(remaining, 0.05))

    def play(self, should_stop: Callable[[], bool] | None = None) -> int:
        """Publish the bag once (or repeatedly with ``loop``); return messages published.

        Parameters
        ----------
        should_stop
            Polled between messages; playback ends when it returns ``True``.
        """
        stop = should_stop or (lambda: False)

        def stopped() -> bool:
            return self._stop_requested or stop() or not self.context.ok()

        count = 0
        while True:
            if not self.messages:
                return count
            bag0 = self.messages[0].log_time_ns
            wall0 = time.monotonic()
            for msg in self.messages:
                if stopped():
                    return count
                if self.rate is not None:
                    target = wall0 + (msg.log_time_ns - bag0) / 1e9 / self.rate
                    self._wait_until(target, wall0, bag0, stopped)
                    if stopped():
                        return count
                self._publish_clock(msg.log_time_ns)
                self._bag_pubs[msg.topic].publish(msg.data)
                count += 1
                self.published += 1
            if not self.loop:
                return count


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='play',
        description='Play a rosbag2 MCAP bag (folder or .mcap file): raw CDR republished '
                    'with the recorded timing and QoS.',
        epilog='ROS arguments go after --ros-args, e.g. --ros-args -r /range:=/range2')
    p.add_argument('bag', metavar='BAG', help='bag folder or .mcap file')
    p.add_argument('-r', '--rate', type=float, default=1.0,
                   help='playback speed factor (default 1.0); 0 = as fast as possible')
    p.add_argument('-l', '--loop', action='store_true', help='repeat until interrupted')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='only play these topics')
    p.add_argument('--clock', action='store_true',
                   help='publish bag time on /clock (best effort, depth 1)')
    p.add_argument('--clock-rate', type=float, default=100.0, metavar='HZ',
                   help='/clock rate between messages [Hz] (default 100)')
    p.add_argument('--delay', type=float, default=0.5, metavar='S',
                   help='wait before the first message so subscribers connect [s] '
                        '(default 0.5)')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run auv_msgs_util play``; returns the exit code."""
    full = list(sys.argv if argv is None else [sys.argv[0], *argv])
    args = _parser().parse_args(rclpy.utilities.remove_ros_args(full)[1:])
    if args.rate < 0:
        print('play: error: --rate must be >= 0', file=sys.stderr)
        return 2
    with StopSignals() as stop:
        return _play(args, full, stop)


def _play(args: argparse.Namespace, full: list[str], stop: StopSignals) -> int:
    context = Context()
    player: BagPlayer | None = None
    try:
        try:
            # Open the bag (summary) before touching ROS, so bad input fails fast and cleanly.
            reader = open_bag(args.bag)
            rclpy.init(args=full, context=context,
                       signal_handler_options=SignalHandlerOptions.NO)
            player = BagPlayer(args.bag, rate=args.rate or None, loop=args.loop,
                               topics=args.topics, clock=args.clock,
                               clock_rate_hz=args.clock_rate, context=context,
                               reader=reader)
        except BagError as exc:
            print(f'play: error: {exc}', file=sys.stderr)
            return EXIT_USAGE
        except Exception as exc:
            print(f'play: error: {str(exc).splitlines()[0]}', file=sys.stderr)
            return 2
        deadline = time.monotonic() + max(0.0, args.delay)
        while time.monotonic() < deadline and not stop.requested:
            time.sleep(0.01)
        player.play(stop)
        return 0  # a stop signal is play's normal end, as for ros2 bag play
    finally:
        if player is not None:
            player.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)


if __name__ == '__main__':
    sys.exit(main())
