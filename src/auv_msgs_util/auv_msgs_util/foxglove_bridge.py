"""Live view of a ROS 2 graph in Foxglove over its WebSocket protocol (``foxglove-sdk``).

``ros2 run auv_msgs_util foxglove_bridge`` (or ``auv-servo run --foxglove``) serves every topic
it discovers as a Foxglove channel: the raw CDR bytes of a raw subscription are forwarded
unchanged (message encoding ``cdr``) with the same ``ros2msg`` schema text the bags carry
(:func:`auv_msgs_util.rosbag2_mcap.message_definition`). Channels appear when a topic gets a
publisher and are closed when its last publisher is gone. ``/clock`` is the server's time
source (``Capability.Time``), so on sim time the app's clock follows simulated time.

The parameters capability maps to the nodes' ROS parameters, named ``/NODE.PARAM`` (as the
C++ ``foxglove_bridge``): a get reads them through each node's parameter services, a set goes
through the node's own ``set_parameters`` service, so its validation applies; a refused set
keeps the node's value and its reason is sent to the client as an error status.

Bound to 127.0.0.1 by default: anyone who reaches the port can read every topic and set
parameters (the protocol has no authentication), so another address only with ``--host``
and a WARN.
"""

from __future__ import annotations

import argparse
import struct
import sys
import threading
import time
from typing import Any, Iterable, Sequence

import foxglove
import rclpy
from foxglove.websocket import Capability, ServerListener
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.msg import ParameterType as RosParameterType
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_parameter_events
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions

from auv_msgs_util.errors import UserError
from auv_msgs_util.foxglove_channels import (BURST_S, DEFAULT_MAX_RATE_HZ, TIME_BROADCAST_NS,
                                             Forward, RateLimit, ServedTopic, check_max_rate)
from auv_msgs_util.foxglove_params import (check_port, is_loopback, split_parameter_name,
                                           to_foxglove_parameter, to_ros_parameter)

from auv_msgs_util.recorder import import_message_type, request_qos_for
from auv_msgs_util.ros_params import clock_ns_function
from auv_msgs_util.rosbag2_mcap import BagError, message_definition
from auv_msgs_util.stop_signals import EXIT_USAGE, StopSignals

__all__ = ['BridgeError', 'DEFAULT_HOST', 'DEFAULT_PORT', 'FoxgloveBridge', 'check_port',
           'is_loopback', 'main', 'split_parameter_name']

DEFAULT_HOST = '127.0.0.1'
DEFAULT_PORT = 8765
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
_CLOCK_TOPIC = '/clock'
_CLOCK_CDR = struct.Struct('<iI')   # builtin_interfaces/Time after the 4-byte CDR header


class BridgeError(UserError):
    """The server cannot start (address in use, not an address of this machine): bad input."""


def _is_hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/') if part)


class FoxgloveBridge(Node):
    """Node serving the ROS graph it sees over the Foxglove WebSocket protocol.

    Parameters
    ----------
    host, port
        Address to bind; ``port=0`` picks a free port (see :attr:`port`).
    node_name
        ROS node name.
    context
        rclpy context (default context when ``None``).
    exclude
        Topics never served.
    include_hidden
        Also serve hidden topics and expose hidden nodes' parameters.
    discovery_period_s
        How often the graph is scanned for topics and nodes [s] (wall clock).
    queue_depth
        Keep-last depth of each subscription.
    parameter_timeout_s
        Longest wait for a node's parameter service [s].
    max_rate_hz
        Messages each channel forwards per second of wall time at most [Hz] (0: all; see
        :data:`DEFAULT_MAX_RATE_HZ`); the others are dropped for the live view only (the
        graph, bags and other subscribers get every one). Settable later as
        :attr:`max_rate_hz`.
    node_kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``parameter_overrides`` with
        ``use_sim_time``: messages are then stamped with simulated time).

    Raises
    ------
    BridgeError
        If the server cannot bind ``host:port`` (before any ROS entity is made).
    """

    def __init__(self, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 node_name: str = 'foxglove_bridge', context: Context | None = None,
                 exclude: Iterable[str] = (), include_hidden: bool = False,
                 discovery_period_s: float = 0.5, queue_depth: int = 100,
                 parameter_timeout_s: float = 2.0,
                 max_rate_hz: float = DEFAULT_MAX_RATE_HZ, **node_kwargs: Any) -> None:
        self._rate = RateLimit(max_rate_hz)   # checked before the server starts
        self._fx = foxglove
        self._fx_context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=node_name, host=host, port=port, context=self._fx_context,
                capabilities=[Capability.Parameters, Capability.Time],
                supported_encodings=[MESSAGE_ENCODING], server_listener=_Listener(self))
        except (RuntimeError, OSError, ValueError) as exc:
            raise BridgeError(f'--host {host} --port {port}: cannot serve there '
                              f'({str(exc).splitlines()[0]})') from None
        try:
            super().__init__(node_name, context=context, **node_kwargs)
        except Exception:
            self._server.stop()
            raise
        self.host = host
        if not is_loopback(host):
            self.get_logger().warning(
                f'serving on {host}:{self.port}, not only this machine: anyone who reaches '
                'it can read every topic and set every parameter (the Foxglove WebSocket '
                'protocol has no authentication)')
        self._exclude = {self.resolve_topic_name(t) for t in exclude}
        self._include_hidden = include_hidden
        self._depth = int(queue_depth)
        self._timeout = float(parameter_timeout_s)
        self._lock = threading.Lock()
        self._discover_lock = threading.Lock()
        self._sync_lock = threading.Lock()
        self._topics: dict[str, ServedTopic] = {}
        self._tapped: set[str] = set()   # topics forwarded by tap(), never subscribed to
        self._param_clients: dict[str, AsyncParameterClient] = {}  # '/ns/node' -> client
        self._types: dict[str, int] = {}                     # '/node.param' -> ROS type
        self._warned: set[str] = set()
        self._last_time_ns = -1
        self._last_time_wall_ns = 0
        self._now_ns = clock_ns_function(self.get_clock())
        # client (un)subscriptions arrive on the server's threads; ROS subscriptions are made
        # and destroyed on the executor's thread within 20 ms (EventsExecutor has no guard
        # conditions to wake it)
        self._resync = False
        self._any_client = False   # some client subscribes to some channel
        self._sync_timer = self.create_timer(
            0.02, self._maybe_sync, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._closed = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(discovery_period_s, self.discover_now, clock=steady)
        self._events = self.create_subscription(ParameterEvent, '/parameter_events',
                                                self._on_parameter_event,
                                                qos_profile_parameter_events)
        self.discover_now()
        self.get_logger().info(f'Foxglove WebSocket server on ws://{host}:{self.port}')

    # -- public API ----------------------------------------------------------------------
    @property
    def max_rate_hz(self) -> float:
        """Messages each channel forwards per wall second on average at most [Hz] (0: every
        one), in bursts of up to :data:`~auv_msgs_util.foxglove_channels.BURST_S` of it."""
        return self._rate.max_rate_hz

    @max_rate_hz.setter
    def max_rate_hz(self, value: float) -> None:
        self._rate.max_rate_hz = value   # the one bucket every tap and subscription uses

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return int(self._server.port)

    def served_topics(self) -> dict[str, str]:
        """Topic -> type of the channels currently advertised."""
        with self._lock:
            return {t: v.type_name for t, v in self._topics.items()}

    def subscribed_topics(self) -> list[str]:
        """Topics with a ROS subscription now (a client wants them, and /clock)."""
        with self._lock:
            return sorted(t for t, v in self._topics.items() if v.sub is not None)

    def parameter_nodes(self) -> list[str]:
        """Fully qualified names of the nodes whose parameters are exposed."""
        with self._lock:
            return sorted(self._param_clients)

    def tap(self, publisher: Any) -> None:
        """Forward what an in-process ``publisher`` publishes without a ROS subscription.

        The publisher's ``publish`` is wrapped: while a client subscribes to the topic's
        channel and :attr:`max_rate_hz` allows, the message is serialized once, published as
        those CDR bytes and logged to the channel; otherwise it is published as before (and a
        ``/clock`` read for the time broadcast while any client subscribes to a channel). This
        saves the middleware delivery and executor callback per message of a subscription
        in the same process (``auv-servo run --foxglove`` taps every graph publisher). The
        channel itself is still advertised by discovery, as for any topic.
        """
        topic = publisher.topic_name
        publish = publisher.publish
        topics = self._topics
        now_ns = self._now_ns
        on_clock = self._on_clock if topic == _CLOCK_TOPIC else None

        on_clock_ns = self._on_clock_ns
        due = self._rate.due

        def tapped_publish(msg: Any) -> None:
            served = topics.get(topic)
            wanted = served is not None and (served.clients > 0 or (
                on_clock is not None and self._any_client))
            if not wanted or not getattr(publisher, 'is_activated', True):
                publish(msg)       # (an inactive lifecycle publisher drops it)
                return
            forward = served.clients > 0 and due(served)
            if not forward and not isinstance(msg, bytes):
                # over max_rate_hz, or /clock for the time broadcast only: published as it
                # is, not serialized here (a lockstep run publishes /clock every plant step
                # and its topics at up to 100x their rate)
                publish(msg)
                if on_clock is not None:
                    stamp = msg.clock
                    on_clock_ns(stamp.sec * 1_000_000_000 + stamp.nanosec)
                return
            data = msg if isinstance(msg, bytes) else serialize_message(msg)
            publish(data)
            if forward:
                served.channel.base.log(data, now_ns(), None)
            if on_clock is not None:
                on_clock(data)

        publisher.publish = tapped_publish
        with self._lock:
            self._tapped.add(topic)
        self._sync_subscriptions()

    def discover_now(self) -> None:
        """Scan the graph: advertise new topics, close vanished ones, find parameter nodes."""
        with self._discover_lock:
            if not self._closed:
                self._discover()

    def _discover(self) -> None:
        try:
            graph = dict(self.get_topic_names_and_types())
            nodes = self.get_node_names_and_namespaces()
        except Exception:  # graph queries fail only during shutdown
            return
        for topic, types in graph.items():
            if topic in self._topics or topic in self._exclude:
                continue
            if _is_hidden(topic) and not self._include_hidden:
                continue
            if len(types) != 1:
                self._warn_once(topic, f'not serving {topic}: it has several types {types}')
                continue
            self._advertise(topic, types[0])
        for topic in list(self._topics):
            if topic not in graph or self.count_publishers(topic) == 0:
                self._unadvertise(topic)
        own = self.get_fully_qualified_name()
        seen = set()
        for name, ns in nodes:
            fqn = (ns.rstrip('/') + '/' + name) if ns != '/' else '/' + name
            if fqn == own or (_is_hidden(fqn) and not self._include_hidden):
                continue
            seen.add(fqn)
            if fqn not in self._param_clients:
                client = AsyncParameterClient(self, fqn)
                with self._lock:
                    self._param_clients[fqn] = client
        for fqn in set(self._param_clients) - seen:
            with self._lock:
                client = self._param_clients.pop(fqn)
            self._destroy_param_client(client)

    def close(self) -> None:
        """Stop the server, close every channel and destroy the node."""
        if self._closed:
            return
        with self._discover_lock:
            self._closed = True
        self._server.stop()
        for topic in list(self._topics):
            self._unadvertise(topic)
        for client in self._param_clients.values():
            self._destroy_param_client(client)
        self._param_clients.clear()
        self.destroy_node()

    def _destroy_param_client(self, client: AsyncParameterClient) -> None:
        for name in ('get_parameter', 'list_parameter', 'set_parameter', 'get_parameter_types',
                     'describe_parameters', 'set_parameters_atomically'):
            srv_client = getattr(client, f'_{name}_client', None)
            if srv_client is not None:
                self.destroy_client(srv_client)

    def _on_parameter_event(self, event: Any) -> None:
        # keep the app's parameter panel current when a value changes by any other way
        node = event.node
        if node not in self._param_clients:
            return
        changed = [to_foxglove_parameter(f'{node}.{p.name}', parameter_value_to_python(p.value))
                   for p in list(event.new_parameters) + list(event.changed_parameters)]
        if changed:
            self._server.publish_parameter_values(changed)

    # -- topics --------------------------------------------------------------------------
    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _advertise(self, topic: str, type_name: str) -> None:
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return   # subscribers only: QoS offers unknown, try again later
        try:
            msg_type = import_message_type(type_name)
            schema = message_definition(type_name)
        except BagError as exc:
            self._warn_once(topic, f'not serving {topic}: {exc}')
            return
        channel = self._fx.Channel(
            topic, message_encoding=MESSAGE_ENCODING, context=self._fx_context,
            schema=self._fx.Schema(name=type_name, encoding=SCHEMA_ENCODING,
                                   data=schema.encode()))
        qos = request_qos_for([i.qos_profile for i in infos], self._depth)
        with self._lock:
            self._topics[topic] = ServedTopic(type_name, msg_type, qos, channel)
        self._sync_subscriptions()
        self.get_logger().debug(f'serving {topic} [{type_name}]')

    def _unadvertise(self, topic: str) -> None:
        with self._lock:
            served = self._topics.pop(topic)
        if served.sub is not None:
            self.destroy_subscription(served.sub)
        served.channel.close()

    def _client_subscribed(self, topic: str, change: int) -> None:
        with self._lock:
            served = self._topics.get(topic)
            if served is not None:
                served.clients = max(0, served.clients + change)
            self._any_client = any(v.clients > 0 for v in self._topics.values())
            self._resync = True

    def _maybe_sync(self) -> None:
        if self._resync:
            self._resync = False
            self._sync_subscriptions()

    def _sync_subscriptions(self) -> None:
        """Subscribe to the topics clients want (and /clock while any client subscribes to a
        channel), never to a tapped one; drop the others."""
        with self._sync_lock:   # discover_now() may run on another thread than the timer
            self._sync_subscriptions_locked()

    def _sync_subscriptions_locked(self) -> None:
        with self._lock:
            any_client = any(v.clients > 0 for v in self._topics.values())
            todo = [(t, v) for t, v in self._topics.items()
                    if (t not in self._tapped and (v.clients > 0 or (
                        t == _CLOCK_TOPIC and any_client))) != (v.sub is not None)]
        for topic, served in todo:
            if served.sub is None:
                forward = Forward(served, self._rate, self._now_ns,
                                   self._on_clock if topic == _CLOCK_TOPIC else None)
                served.sub = self.create_subscription(served.msg_type, topic, forward,
                                                      served.qos, raw=True)
            else:
                sub, served.sub = served.sub, None
                self.destroy_subscription(sub)

    def _on_clock(self, data: bytes) -> None:
        sec, nsec = _CLOCK_CDR.unpack_from(data, 4)
        self._on_clock_ns(sec * 1_000_000_000 + nsec)

    def _on_clock_ns(self, ns: int) -> None:
        # at most every TIME_BROADCAST_NS of wall time: a lockstep run publishes /clock
        # 10,000 times a second
        wall = time.monotonic_ns()
        if wall - self._last_time_wall_ns < TIME_BROADCAST_NS:
            return
        if ns != self._last_time_ns:
            self._last_time_ns = ns
            self._last_time_wall_ns = wall
            self._server.broadcast_time(ns)

    # -- parameters (called on the server's threads) -------------------------------------
    def _wait(self, future: Any) -> Any:
        deadline = time.monotonic() + self._timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError(f'no answer within {self._timeout} s')
            time.sleep(0.002)
        return future.result()

    def _client(self, node: str) -> AsyncParameterClient:
        with self._lock:
            client = self._param_clients.get(node)
        if client is None:
            raise LookupError(f'no node {node} in the graph (nodes: '
                              f'{", ".join(self.parameter_nodes()) or "none"})')
        return client

    def get_parameters(self, names: Sequence[str]) -> list[Any]:
        """Foxglove parameters for ``names`` (all of every node when empty); a name whose
        node or parameter does not exist is left out."""
        wanted: dict[str, list[str] | None] = {}
        if not names:
            wanted = {node: None for node in self.parameter_nodes()}
        for name in names:
            try:
                node, param = split_parameter_name(name)
            except ValueError:
                continue
            entry = wanted.setdefault(node, [])
            if entry is not None:
                entry.append(param)
        out = []
        for node, params in wanted.items():
            try:
                client = self._client(node)
                if params is None:
                    params = list(self._wait(client.list_parameters()).result.names)
                values = self._wait(client.get_parameters(params)).values
            except (LookupError, TimeoutError) as exc:
                self._warn_once('get' + node, f'parameters of {node}: {exc}')
                continue
            for param, value in zip(params, values):
                full = f'{node}.{param}'
                if value.type == RosParameterType.PARAMETER_NOT_SET:
                    continue
                self._types[full] = value.type
                out.append(to_foxglove_parameter(full, parameter_value_to_python(value)))
        return out

    def set_parameters(self, params: Sequence[Any]) -> tuple[list[Any], list[str]]:
        """Set Foxglove parameters through each node's service.

        Returns
        -------
        values : list
            The values now in force for the names asked (the old value where refused).
        errors : list of str
            One line per refused parameter: ``/NODE.PARAM: reason``.
        """
        errors: list[str] = []
        by_node: dict[str, list[tuple[str, Any]]] = {}
        for p in params:
            try:
                node, param = split_parameter_name(p.name)
            except ValueError as exc:
                errors.append(str(exc))
                continue
            by_node.setdefault(node, []).append((param, p.get_value()))
        names = []
        for node, items in by_node.items():
            try:
                client = self._client(node)
                ros = [to_ros_parameter(k, v, self._types.get(f'{node}.{k}')) for k, v in items]
                results = self._wait(client.set_parameters(ros)).results
            except (LookupError, TimeoutError, TypeError) as exc:
                errors.extend(f'{node}.{k}: {exc}' for k, _ in items)
                continue
            for (param, _), result in zip(items, results):
                names.append(f'{node}.{param}')
                if not result.successful:
                    errors.append(f'{node}.{param}: {result.reason}')
        for line in errors:
            self.get_logger().warning(f'parameter set refused: {line}')
            self._server.publish_status(line, self._fx.StatusLevel.Error)
        return self.get_parameters(names), errors


class _Listener(ServerListener):
    """foxglove-sdk ServerListener: parameter requests to the bridge node (the other
    callbacks keep the protocol's defaults)."""

    def __init__(self, bridge: FoxgloveBridge) -> None:
        self._bridge = bridge

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._bridge._client_subscribed(channel.topic, +1)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self._bridge._client_subscribed(channel.topic, -1)

    def on_get_parameters(self, client: Any, param_names: list[str],
                          request_id: str | None = None) -> list[Any]:
        return self._bridge.get_parameters(param_names)

    def on_set_parameters(self, client: Any, parameters: list[Any],
                          request_id: str | None = None) -> list[Any]:
        return self._bridge.set_parameters(parameters)[0]


# -- command line -----------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='foxglove_bridge',
        description='Serve every ROS 2 topic of this domain over the Foxglove WebSocket '
                    'protocol (foxglove-sdk): raw CDR with the ros2msg schemas of the bags, '
                    'topics appearing and disappearing as the graph changes, /clock as the '
                    "time source, and the nodes' ROS parameters in Foxglove's parameter "
                    'panel (sets go through each node\'s parameter service: refused values '
                    'show the reason). Open it in the Foxglove app: Open connection -> '
                    'Foxglove WebSocket -> ws://127.0.0.1:8765, then Import layout '
                    'docs/foxglove_layout.json. Stop with Ctrl-C or SIGTERM.',
        epilog='ROS arguments go after --ros-args, e.g. --ros-args -p use_sim_time:=true '
               '(stamp messages with simulated time).')
    p.add_argument('--host', default=DEFAULT_HOST,
                   help=f'address to bind (default {DEFAULT_HOST}: this machine only; any '
                        'other address lets every host that reaches it read all topics and '
                        'set parameters, and is warned about)')
    p.add_argument('--port', type=int, default=DEFAULT_PORT,
                   help=f'TCP port, 0 = any free port (default {DEFAULT_PORT})')
    p.add_argument('-x', '--exclude', action='append', default=[], metavar='TOPIC',
                   help='topic not to serve (repeatable)')
    p.add_argument('--include-hidden', action='store_true',
                   help='also serve hidden topics and hidden nodes\' parameters')
    p.add_argument('--max-rate', type=float, default=DEFAULT_MAX_RATE_HZ, metavar='HZ',
                   help='messages each channel forwards per second of wall time on average '
                        f'at most, in bursts of {BURST_S:g} s of it; the rest are dropped for '
                        'the live view only (bags and other subscribers get all; default '
                        f'{DEFAULT_MAX_RATE_HZ:g}: every message of a topic up to 100 Hz at '
                        'real time; 0 = every message)')
    p.add_argument('--discovery-period', type=float, default=0.5, metavar='S',
                   help='how often the graph is scanned for new topics and nodes [s] '
                        '(default 0.5)')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run auv_msgs_util foxglove_bridge``; returns the exit code."""
    full = list(sys.argv if argv is None else [sys.argv[0], *argv])
    parser = _parser()
    args = parser.parse_args(rclpy.utilities.remove_ros_args(full)[1:])
    problem = check_port(args.port)
    if problem is None and not args.discovery_period > 0:
        problem = f'--discovery-period = {args.discovery_period} is not allowed: must be > 0 s'
    if problem is None:
        try:
            check_max_rate(args.max_rate)
        except UserError as exc:
            problem = str(exc)
    if problem:
        parser.error(problem)
    from rclpy.experimental import EventsExecutor
    with StopSignals() as stop:
        context = Context()
        try:
            rclpy.init(args=full, context=context,
                       signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # e.g. malformed --ros-args
            print(f'foxglove_bridge: error: cannot initialize ROS: {str(exc).splitlines()[0]}',
                  file=sys.stderr)
            return EXIT_USAGE
        try:
            try:
                bridge = FoxgloveBridge(host=args.host, port=args.port, context=context,
                                        exclude=args.exclude,
                                        include_hidden=args.include_hidden,
                                        discovery_period_s=args.discovery_period,
                                        max_rate_hz=args.max_rate)
            except BridgeError as exc:
                print(f'foxglove_bridge: error: {exc}', file=sys.stderr)
                return EXIT_USAGE
            executor = EventsExecutor(context=context)
            executor.add_node(bridge)
            while not stop.requested:
                executor.spin_once(timeout_sec=0.1)
            executor.remove_node(bridge)
            bridge.close()
            executor.shutdown(timeout_sec=1.0)
            return 0
        finally:
            rclpy.try_shutdown(context=context)


if __name__ == '__main__':
    sys.exit(main())
