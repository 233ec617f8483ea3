"""Record ROS 2 topics into a rosbag2-compatible MCAP bag (``ros2 run auv_msgs_util record``).

Subscriptions are raw (CDR bytes, no deserialization). Each message is logged at its
receive time on the node clock (sim time when ``use_sim_time`` is set, so bags line up
with ``/clock``) and published-at the sender's DDS source timestamp. An owner in the same
process may hand the serialized messages of some topics in itself (``fed_topics``,
:meth:`BagRecorder.fed_queue`): those topics get no subscription.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from datetime import datetime
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from auv_msgs_util.ros_params import clock_ns_function
from auv_msgs_util.rosbag2_mcap import (FLUSH_BYTES, FLUSH_LOG_PERIOD_S, BagError,
                                        Rosbag2Writer, message_definition, qos_profile_to_yaml)
from auv_msgs_util.stop_signals import EXIT_INCOMPLETE, EXIT_USAGE, StopSignals
from auv_msgs_util.validation import require_int

__all__ = ['BagRecorder', 'import_message_type', 'main', 'request_qos_for']


def import_message_type(type_name: str) -> type:
    """Return the Python class for ``pkg/msg/Type`` (``importlib`` of ``pkg.msg``).

    Raises
    ------
    BagError
        If the type name is malformed or its package is not importable.
    """
    parts = type_name.split('/')
    if len(parts) != 3 or not all(parts):
        raise BagError(f"message type name {type_name!r} is not of the form 'pkg/msg/Type'")
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise BagError(f'message type {type_name} is not installed (no Python module '
                       f'{pkg}.{kind}.{name})') from None


#: Keep-last depth of the recorder's subscriptions: 0.31 s of a 32,000 msg/s topic. A reliable
#: keep-last reader drops what it cannot hold while the recorder's thread is held up (chunk
#: compression, the scheduler); with 1000 the end-to-end benchmark at 32,000 msg/s lost
#: 12-1544 messages in 9 of 10 runs, with 10,000 none in 10 of 10
#: (``benchmarks/bench_recorder_e2e.py --depth-study 5``, twice). Samples are allocated as
#: they arrive, so the depth costs memory only while the recorder is behind.
DEFAULT_QUEUE_DEPTH = 10_000


def request_qos_for(endpoint_profiles: Sequence[QoSProfile],
                    depth: int = DEFAULT_QUEUE_DEPTH) -> QoSProfile:
    """QoS a recorder should request to connect to every offering publisher (as rosbag2).

    Reliable only if all publishers are reliable, transient-local only if all are;
    keep-last ``depth`` (:data:`DEFAULT_QUEUE_DEPTH`) so bursts are not dropped.
    """
    reliable = bool(endpoint_profiles) and all(
        p.reliability == ReliabilityPolicy.RELIABLE for p in endpoint_profiles)
    latched = bool(endpoint_profiles) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in endpoint_profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _is_hidden(topic: str) -> bool:
    return any(part.startswith('_') for part in topic.split('/') if part)


class BagRecorder(Node):
    """Node that records topics to a rosbag2 MCAP bag.

    Parameters
    ----------
    bag_dir
        Bag folder to create (must not exist or be empty, unless ``overwrite``).
    topics
        Topics to record (relative names are resolved against the node namespace).
    all_topics
        Record every topic that appears (periodic discovery); hidden topics are skipped
        unless ``include_hidden``.
    node_name
        ROS node name.
    context
        rclpy context to create the node in (default context when ``None``).
    exclude
        Topics never recorded.
    discovery_period_s
        How often the graph is scanned for new publishers [s].
    queue_depth
        Keep-last depth of each subscription.
    flush_period_s
        Maximum wall time before received data reaches the disk [s].
    flush_log_period_s, flush_bytes
        Also flush before the unflushed messages span this much log time [s] or this much
        message data [B] (see :class:`~auv_msgs_util.rosbag2_mcap.Rosbag2Writer`).
    overwrite
        Replace an existing bag in ``bag_dir``.
    compression
        MCAP chunk compression (``'zstd'`` or ``'none'``).
    include_hidden
        Also record hidden topics with ``--all``.
    fed_topics
        Topics whose messages the owner hands in (:meth:`fed_queue`, written by
        :meth:`drain`) instead of a subscription; recorded once a publisher is discovered,
        as any other topic.
    node_kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    BagError
        If the bag cannot be created (before any ROS entity is made).
    """

    def __init__(self, bag_dir: str | os.PathLike[str], topics: Iterable[str] | None = None,
                 all_topics: bool = False, *, node_name: str = 'bag_recorder',
                 context: Context | None = None, exclude: Iterable[str] = (),
                 discovery_period_s: float = 0.5, queue_depth: int = DEFAULT_QUEUE_DEPTH,
                 flush_period_s: float = 1.0, compression: str = 'zstd',
                 include_hidden: bool = False, message_info: bool = True,
                 flush_log_period_s: float | None = FLUSH_LOG_PERIOD_S,
                 flush_bytes: int | None = FLUSH_BYTES, overwrite: bool = False,
                 fed_topics: Iterable[str] = (), **node_kwargs: Any) -> None:
        # rclpy.experimental.EventsExecutor cannot deliver MessageInfo (two-argument raw
        # callbacks fail with SystemError); without it publish time = receive time.
        self._message_info = message_info
        topic_list = list(topics or [])
        if not topic_list and not all_topics:
            raise BagError('nothing to record: give topics or all_topics=True')
        depth = require_int('queue_depth', queue_depth, ge=1)   # before the bag folder exists
        writer = Rosbag2Writer(bag_dir, compression=compression,
                               flush_period_s=flush_period_s,
                               flush_log_period_s=flush_log_period_s,
                               flush_bytes=flush_bytes, overwrite=overwrite)
        try:
            super().__init__(node_name, context=context, **node_kwargs)
        except Exception:
            writer.close()
            raise
        self._writer = writer
        self._now_ns = clock_ns_function(self.get_clock())   # receive time on the node clock
        self._all = bool(all_topics)
        self._wanted = [self.resolve_topic_name(t) for t in topic_list]
        self._exclude = {self.resolve_topic_name(t) for t in exclude}
        self._include_hidden = include_hidden
        self._depth = depth
        self._subs: dict[str, Any] = {}
        # topic -> (CDR bytes, publish time [ns]) handed in by the owner, not yet written
        self._fed: dict[str, list[tuple[bytes, int]]] = {
            self.resolve_topic_name(t): [] for t in fed_topics}
        self._order: list[str] = []     # recorded topics, in the order they were added
        self._fed_added: set[str] = set()
        self._warned: set[str] = set()
        self._closed = False
        self.error: BagError | None = None
        self.on_error: Callable[[BagError], None] | None = None
        self._discovery_timer = self.create_timer(discovery_period_s, self._discover)
        self._flush_timer = self.create_timer(min(0.25, flush_period_s / 2.0),
                                              self._writer.maybe_flush)
        self._discover()

    # -- public API ----------------------------------------------------------------------
    @property
    def bag_dir(self) -> str:
        """The bag folder being written."""
        return str(self._writer.bag_dir)

    def subscribed_topics(self) -> dict[str, str]:
        """Topic -> type of the topics currently being recorded."""
        return self._writer.topics

    def recorded_counts(self) -> dict[str, int]:
        """Messages written so far per topic (compare with what publishers sent)."""
        return self._writer.message_counts()

    def recording_status(self) -> dict[str, Any]:
        """Whether the bag holds everything received: ``complete``, ``messages_kept``,
        ``messages_received`` and the one-line ``error`` (``None`` when complete)."""
        error = self._writer.error or self.error
        return {'complete': error is None, 'messages_kept': self._writer.messages_kept,
                'messages_received': self._writer.messages_offered,
                'error': None if error is None else str(error)}

    def discover_now(self) -> None:
        """Scan the ROS graph for recordable topics immediately."""
        self._discover()

    def fed_queue(self, topic: str) -> list[tuple[bytes, int]] | None:
        """The list the owner appends ``(CDR bytes, publish time [ns])`` of ``topic`` to
        (one of ``fed_topics``; None for any other topic). :meth:`drain` writes and empties
        it once the topic is recorded (a publisher discovered)."""
        return self._fed.get(self.resolve_topic_name(topic))

    def drain(self) -> int:
        """Write every message waiting in the subscriptions (and the fed queues) now, topic
        by topic in the order the topics were added; return how many.

        For a recorder whose node is on no executor: its owner's loop calls this instead of
        an executor calling back once per message. ``auv-servo run`` in lockstep drains at the
        end of each control tick, so each message is logged at the first ``/clock`` at or after
        its send time. Messages are taken raw with their ``MessageInfo``: the publish time is
        the sender's DDS source timestamp. Also flushes when ``flush_period_s`` has passed (the
        flush timer needs an executor). A write error stops the recording as in a callback.
        """
        record = self._record
        written = 0
        if self.error is not None:
            return 0
        subs, fed = self._subs, self._fed
        batches: list[tuple[str, list[tuple[bytes, int]]]] = []
        for topic in list(self._order):
            queue = fed.get(topic)
            if queue is not None:
                if queue:
                    batches.append((topic, queue[:]))
                    del queue[:]
                continue
            if batches:      # the fed topics before this one, in the order of the topics
                if not self._write_batches(batches):
                    return written
                written += sum(len(b) for _, b in batches)
                batches = []
            sub = subs.get(topic)
            if sub is None:
                continue
            handle, msg_type = sub.handle, sub.msg_type
            taken = handle.take_message(msg_type, True)
            while taken is not None:
                if not record(topic, taken[0], taken[1].get('source_timestamp')):
                    return written
                written += 1
                taken = handle.take_message(msg_type, True)
        if batches:
            if not self._write_batches(batches):
                return written
            written += sum(len(b) for _, b in batches)
        self._writer.maybe_flush()
        return written

    def _write_batches(self, batches: list[tuple[str, list[tuple[bytes, int]]]]) -> bool:
        # the fed messages of a drain in one writer call, logged now as _record logs
        try:
            self._writer.write_batches(batches, self._now_ns())
        except BagError as exc:
            self._on_write_error(exc)
            return False
        return True

    def close(self) -> None:
        """Stop recording, finish the bag (summary + metadata.yaml), log ``bag complete: N
        messages on K topics in DIR`` and destroy the node.

        Raises
        ------
        BagError
            If finishing the bag failed (also kept in :attr:`error`).
        """
        if self._closed:
            return
        self._closed = True
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        try:
            self._writer.close()
        except BagError as exc:
            self.error = self.error or exc
            raise
        else:
            counts = self._writer.message_counts()
            self.get_logger().info(
                f'bag complete: {sum(counts.values())} messages on {len(counts)} '
                f'topic{"" if len(counts) == 1 else "s"} in {self.bag_dir}')
        finally:
            self.destroy_node()

    # -- internals -----------------------------------------------------------------------
    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _discover(self) -> None:
        if self._closed or self.error is not None:
            return
        try:
            graph = dict(self.get_topic_names_and_types())
        except Exception:
            return
        if self._all:
            candidates = [t for t in graph
                          if self._include_hidden or not _is_hidden(t)]
        else:
            candidates = [t for t in self._wanted if t in graph]
        for topic in candidates:
            if topic in self._subs or topic in self._exclude or topic in self._fed_added:
                continue
            types = graph[topic]
            if len(types) != 1:
                self._warn_once(topic, f'not recording {topic}: it has several types {types}')
                continue
            self._subscribe(topic, types[0])

    def _subscribe(self, topic: str, type_name: str) -> None:
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return  # only subscribers so far; QoS offers unknown, try again later
        try:
            msg_type = import_message_type(type_name)
            try:
                schema = message_definition(type_name)
            except BagError as exc:
                self._warn_once(topic + '#schema', f'{topic}: {exc}; schema left empty')
                schema = ''
            profiles = [i.qos_profile for i in infos]
            type_hash = str(infos[0].topic_type_hash)
            self._writer.add_topic(topic, type_name, schema_text=schema,
                                   qos_profiles_yaml=qos_profile_to_yaml(profiles),
                                   type_hash='' if type_hash == 'INVALID' else type_hash)
        except BagError as exc:
            self._warn_once(topic, f'not recording {topic}: {exc}')
            return
        self._order.append(topic)
        if topic in self._fed:
            self._fed_added.add(topic)
            self.get_logger().info(f'recording {topic} [{type_name}] (handed in)')
            return
        record = self._record

        def callback_with_info(data: bytes, info: dict[str, Any]) -> None:
            record(topic, data, info.get('source_timestamp'))

        def callback_without_info(data: bytes) -> None:
            record(topic, data, None)

        callback = callback_with_info if self._message_info else callback_without_info

        self._subs[topic] = self.create_subscription(
            msg_type, topic, callback, request_qos_for(profiles, self._depth), raw=True)
        self.get_logger().info(f'recording {topic} [{type_name}]')

    def _record(self, topic: str, data: bytes, publish_ns: int | None) -> bool:
        """Write one received message, logged now on the node clock, published at
        ``publish_ns`` (the receive time when unknown); False once a write error stopped the
        recording (:meth:`_on_write_error`)."""
        log_ns = self._now_ns()
        try:
            self._writer.write(topic, data, log_ns, publish_ns or log_ns)
        except BagError as exc:
            self._on_write_error(exc)
            return False
        return True

    def _on_write_error(self, exc: BagError) -> None:
        if self.error is not None:
            return
        self.error = exc
        self.get_logger().error(str(exc))
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        if self.on_error is not None:
            self.on_error(exc)


def _default_bag_name() -> str:
    return datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='record',
        description='Record ROS 2 topics into a rosbag2-compatible MCAP bag folder '
                    '(metadata.yaml + <name>_0.mcap, zstd chunks). Stop with Ctrl-C or '
                    'SIGTERM: the bag is finished cleanly. Data reaches the disk at least '
                    'every --flush-period seconds; a killed recorder leaves a prefix that '
                    '`auv-servo bag repair BAG` completes.',
        epilog='ROS arguments go after --ros-args, e.g. '
               '--ros-args -r __node:=rec -p use_sim_time:=true')
    p.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    p.add_argument('-a', '--all', action='store_true',
                   help='record all topics, including ones that appear later')
    p.add_argument('-o', '--output', metavar='DIR',
                   help='bag folder to create (default: rosbag2_YYYY_MM_DD-HH_MM_SS)')
    p.add_argument('-x', '--exclude', action='append', default=[], metavar='TOPIC',
                   help='topic not to record (repeatable)')
    p.add_argument('--include-hidden', action='store_true',
                   help='with --all, also record hidden topics')
    p.add_argument('-d', '--max-duration', type=float, default=None, metavar='S',
                   help='stop after S seconds [s]')
    p.add_argument('--flush-period', type=float, default=1.0, metavar='S',
                   help='maximum wall time before data reaches the disk [s] (default 1.0)')
    p.add_argument('--flush-message-time', type=float, default=FLUSH_LOG_PERIOD_S,
                   metavar='S', help='flush before unflushed messages span S s of message '
                   f'(receive) time, e.g. sim time [s] (default {FLUSH_LOG_PERIOD_S})')
    p.add_argument('--flush-bytes', type=int, default=FLUSH_BYTES, metavar='N',
                   help='flush before N bytes of message data are unflushed '
                        f'(default {FLUSH_BYTES})')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing bag in --output (default: refuse)')
    p.add_argument('--compression', choices=('zstd', 'none'), default='zstd',
                   help='MCAP chunk compression (default zstd)')
    p.add_argument('--queue-depth', type=int, default=DEFAULT_QUEUE_DEPTH, metavar='N',
                   help='subscription keep-last depth (default %(default)s: 0.3 s of a '
                        '32,000 msg/s topic)')
    p.add_argument('--executor', choices=('events', 'single'), default='events',
                   help='events (default): rclpy EventsExecutor, about 10x the message rate, '
                        'publish time recorded = receive time (it delivers no MessageInfo); '
                        'single: SingleThreadedExecutor, records the sender\'s publish time')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run auv_msgs_util record``; returns the exit code."""
    full = list(sys.argv if argv is None else [sys.argv[0], *argv])
    user_args = rclpy.utilities.remove_ros_args(full)[1:]
    parser = _parser()
    args = parser.parse_args(user_args)
    if not args.topics and not args.all:
        parser.error('give at least one TOPIC or --all')
    if args.topics and args.all:
        parser.error('give either TOPICs or --all, not both')
    for name in ('flush_period', 'flush_message_time', 'flush_bytes'):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be > 0")
    if args.queue_depth < 1:
        parser.error(f'--queue-depth {args.queue_depth} is not allowed: must be >= 1 (the '
                     'keep-last depth of each subscription)')
    with StopSignals() as stop:
        return _record(args, full, stop)


def _record(args: argparse.Namespace, full: list[str], stop: StopSignals) -> int:
    context = Context()
    try:
        rclpy.init(args=full, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:
        print(f'record: error: cannot initialize ROS: {str(exc).splitlines()[0]}',
              file=sys.stderr)
        return EXIT_USAGE
    recorder: BagRecorder | None = None
    try:
        try:
            recorder = BagRecorder(args.output or _default_bag_name(), args.topics,
                                   all_topics=args.all, context=context,
                                   exclude=args.exclude, flush_period_s=args.flush_period,
                                   compression=args.compression,
                                   include_hidden=args.include_hidden,
                                   queue_depth=args.queue_depth,
                                   flush_log_period_s=args.flush_message_time,
                                   flush_bytes=args.flush_bytes, overwrite=args.overwrite,
                                   message_info=(args.executor == 'single'))
        except BagError as exc:
            print(f'record: error: {exc}', file=sys.stderr)
            return EXIT_USAGE
        if args.executor == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor(context=context)
        else:
            executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder)
        deadline = (time.monotonic() + args.max_duration) if args.max_duration else None
        never = Future()   # serve callbacks without a return to Python per message
        while not stop.requested and recorder.error is None:
            if deadline is not None and time.monotonic() >= deadline:
                break
            executor.spin_until_future_complete(never, timeout_sec=0.05)
        executor.remove_node(recorder)
        failed = recorder.error
        try:
            recorder.close()
        except BagError as exc:
            failed = failed or exc
        recorder = None
        executor.shutdown(timeout_sec=1.0)
        if failed is not None:
            print(f'record: error: {failed}', file=sys.stderr)
            return EXIT_INCOMPLETE
        return 0  # a stop signal is record's normal end, as for ros2 bag record
    finally:
        if recorder is not None:
            try:
                recorder.close()
            except BagError:
                pass
        if context.ok():
            rclpy.shutdown(context=context)


if __name__ == '__main__':
    sys.exit(main())
