"""The Foxglove WebSocket bridge, seen by a real WebSocket client on loopback.

The graph runs on sim time in lockstep in a background thread (paced, so the client keeps
up); the test thread is a Foxglove client (``websockets``, subprotocol ``foxglove.sdk.v1``)
that reads the advertised channels, subscribes, decodes the CDR it receives and sets
parameters through the protocol.
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.serialization import deserialize_message
from std_msgs.msg import String
from websockets.sync.client import connect

from auv_msgs_util.foxglove_bridge import is_loopback, split_parameter_name
from auv_msgs_util.rosbag2_mcap import message_definition
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph.graph import Graph
from auv_plant_sim.graph.setup import GRAPH_TOPICS
from auv_plant_sim.graph.run import run_scenario

SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']   # what the app offers
_MSG = struct.Struct('<BIQ')       # opcode 1, subscription id, log time [ns]
_TIME = struct.Struct('<BQ')       # opcode 2, server time [ns]


class LiveGraph:
    """The servo graph plus the bridge, stepped in a thread; a tap records /range_estimate."""

    def __init__(self, context: Context) -> None:
        # every message forwarded (max_rate 0): the stream test below compares them all
        self.graph = Graph(load_scenario('paper_step'), context=context,
                           foxglove=('127.0.0.1', 0, 0.0))
        self.bridge = self.graph.bridge
        self.tap = rclpy.create_node('tap', context=context)
        self.published: list[bytes] = []
        self.tap.create_subscription(Odometry, '/range_estimate', self.published.append, 1000,
                                     raw=True)
        self.graph.executor.add_node(self.tap)
        self.graph.spin_until(lambda: '/range_estimate' in self.bridge.served_topics()
                              or self.bridge.discover_now(), 'the bridge to see the graph')
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.graph.plant.publish_clock_now()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.graph.step_sim()
                time.sleep(0.001)   # about 10x real time: a client keeps up
        except BaseException as exc:  # reported by close()
            self.error = exc

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=30)
        self.graph.executor.remove_node(self.tap)
        self.tap.destroy_node()
        self.graph.close()
        if self.error is not None:
            raise self.error


@pytest.fixture
def live():
    ctx = Context()
    rclpy.init(context=ctx)
    lg = LiveGraph(ctx)
    try:
        yield lg
    finally:
        lg.close()
        rclpy.try_shutdown(context=ctx)


class Client:
    """A minimal Foxglove WebSocket client: JSON ops and binary frames kept apart."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[str, dict[str, Any]] = {}
        self.ops: list[dict[str, Any]] = []
        self.binary: list[bytes] = []

    def send(self, **op: Any) -> None:
        self.ws.send(json.dumps(op))

    def pump(self, until, timeout_s: float = 10.0) -> None:
        """Receive until ``until()`` holds (or fail after the timeout)."""
        deadline = time.monotonic() + timeout_s
        while not until():
            left = deadline - time.monotonic()
            assert left > 0, f'timed out; ops seen: {[o["op"] for o in self.ops]}'
            try:
                frame = self.ws.recv(timeout=min(left, 0.5))
            except TimeoutError:
                continue
            if isinstance(frame, bytes):
                self.binary.append(frame)
                continue
            op = json.loads(frame)
            self.ops.append(op)
            if op['op'] == 'advertise':
                self.channels.update({c['topic']: c for c in op['channels']})
            elif op['op'] == 'unadvertise':
                gone = set(op['channelIds'])
                self.channels = {t: c for t, c in self.channels.items() if c['id'] not in gone}

    def op(self, name: str, **match: Any) -> dict[str, Any] | None:
        for o in self.ops:
            if o['op'] == name and all(o.get(k) == v for k, v in match.items()):
                return o
        return None

    def set_parameter(self, name: str, value: Any, request_id: str) -> dict[str, Any]:
        self.send(op='setParameters', parameters=[{'name': name, 'value': value}],
                  id=request_id)
        self.pump(lambda: self.op('parameterValues', id=request_id) is not None)
        return self.op('parameterValues', id=request_id)


@pytest.fixture
def client(live):
    with connect(f'ws://127.0.0.1:{live.bridge.port}', subprotocols=SUBPROTOCOLS,
                 max_size=None) as ws:
        yield Client(ws)


@pytest.mark.graph
def test_serves_every_graph_topic_with_the_bags_schemas(live, client):
    # every topic a publisher serves: not the user's /setpoint, not /thruster/wrench (the
    # controller's wrench interface is off by default)
    client.pump(lambda: set(GRAPH_TOPICS) - {'/setpoint', '/thruster/wrench'}
                <= set(client.channels))
    info = client.op('serverInfo')
    assert client.ws.subprotocol == 'foxglove.sdk.v1'
    assert {'parameters', 'time'} <= set(info['capabilities'])
    for topic, type_name in live.bridge.served_topics().items():
        ch = client.channels[topic]
        assert ch['schemaName'] == type_name
        assert (ch['encoding'], ch['schemaEncoding']) == ('cdr', 'ros2msg')
        assert ch['schema'] == message_definition(type_name)   # the bag writer's text
    assert client.channels['/range_estimate']['schemaName'] == 'nav_msgs/msg/Odometry'


@pytest.mark.graph
def test_range_estimate_stream_equals_what_the_graph_published(live, client):
    client.pump(lambda: '/range_estimate' in client.channels)
    channel = client.channels['/range_estimate']['id']
    client.send(op='subscribe', subscriptions=[{'id': 7, 'channelId': channel}])
    frames = lambda: [f for f in client.binary if f[0] == 1]  # noqa: E731
    client.pump(lambda: len(frames()) >= 30)
    payloads = []
    for frame in frames():
        opcode, sub_id, log_ns = _MSG.unpack_from(frame)
        assert sub_id == 7
        payloads.append((log_ns, frame[_MSG.size:]))
    # raw CDR forwarded unchanged: a run of consecutive published messages, none lost
    published = list(live.published)
    first = published.index(payloads[0][1])
    # the bridge forwards a graph message as it is published (FoxgloveBridge.tap), the test's
    # subscriber gets it a spin later: the newest payload may not have reached it yet
    n = min(len(payloads), len(published) - first)
    assert n >= len(payloads) - 1
    assert [p for _, p in payloads[:n]] == published[first:first + n]
    assert live.bridge.subscribed_topics() == []   # graph topics: forwarded by tap(), /clock too
    stamps = []
    for log_ns, data in payloads:
        msg = deserialize_message(data, Odometry)
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert msg.header.frame_id == 'sonar_target'
        assert -10.0 < msg.pose.pose.position.x < 0.0          # x = -range [m]
        # log time = receive time on sim time: in lockstep /clock reaches t_k after the
        # estimate of t_k, so it lags the stamp by at most one control period
        assert 0 <= stamp - log_ns <= 50_000_000
        stamps.append(stamp)
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # /clock drives the server time: non-decreasing simulated nanoseconds
    times = [_TIME.unpack_from(f)[1] for f in client.binary if f[0] == 2]
    assert times and times == sorted(times) and times[-1] > times[0]
    assert times[-1] <= live.graph.plant.sim_time_ns


@pytest.mark.graph
def test_lambda2_set_through_the_protocol_changes_the_node(live, client):
    name = '/sliding_mode_controller.lambda2'
    client.send(op='getParameters', parameterNames=[name], id='g')
    client.pump(lambda: client.op('parameterValues', id='g') is not None)
    assert client.op('parameterValues', id='g')['parameters'] == [
        {'name': name, 'type': 'float64', 'value': 1.0}]
    reply = client.set_parameter(name, 0.25, 's')
    assert reply['parameters'] == [{'name': name, 'type': 'float64', 'value': 0.25}]
    assert live.graph.controller.get_parameter('lambda2').value == 0.25
    # an integer from the app is the double parameter's value (as ros2 param set)
    client.set_parameter(name, 0, 's0')
    assert live.graph.controller.get_parameter('lambda2').value == 0.0
    assert client.op('status') is None


@pytest.mark.graph
def test_phi_minus_one_is_refused_with_the_nodes_reason(live, client):
    reply = client.set_parameter('/sliding_mode_controller.phi', -1, 'p')
    assert reply['parameters'][0]['value'] == pytest.approx(0.3048)  # old value stays
    assert live.graph.controller.get_parameter('phi').value == pytest.approx(0.3048)
    client.pump(lambda: client.op('status') is not None)
    status = client.op('status')
    assert status['level'] == 2   # error
    assert status['message'].startswith('/sliding_mode_controller.phi: ')
    assert 'out of range' in status['message'] and '-1' in status['message']


@pytest.mark.graph
def test_unknown_parameter_refused_with_did_you_mean(live, client):
    client.set_parameter('/sliding_mode_controller.lamda2', 0.5, 'u')
    client.pump(lambda: client.op('status') is not None)
    assert "did you mean 'lambda2'" in client.op('status')['message']
    client.set_parameter('/no_such_node.x', 1.0, 'n')
    client.pump(lambda: len([o for o in client.ops if o['op'] == 'status']) >= 2)
    assert 'no node /no_such_node' in [o for o in client.ops if o['op'] == 'status'][1]['message']


@pytest.mark.graph
def test_get_all_lists_every_nodes_parameters(live, client):
    client.send(op='getParameters', parameterNames=[], id='all')
    client.pump(lambda: client.op('parameterValues', id='all') is not None)
    names = {p['name'] for p in client.op('parameterValues', id='all')['parameters']}
    assert {'/sliding_mode_controller.phi', '/range_estimator.gate_threshold',
            '/plant_sim.current'} <= names
    assert not any(n.startswith('/foxglove_bridge.') for n in names)


@pytest.mark.graph
def test_topics_appear_and_disappear_with_their_publishers(live, client):
    client.pump(lambda: '/range_estimate' in client.channels)
    assert '/extra' not in client.channels
    node = rclpy.create_node('extra_pub', context=live.graph.context)
    pub = node.create_publisher(String, '/extra', 10)
    try:
        live.bridge.discover_now()
        client.pump(lambda: '/extra' in client.channels)
        assert client.channels['/extra']['schemaName'] == 'std_msgs/msg/String'
        node.destroy_publisher(pub)
        deadline = time.monotonic() + 10
        while '/extra' in live.bridge.served_topics() and time.monotonic() < deadline:
            time.sleep(0.05)
            live.bridge.discover_now()
        client.pump(lambda: '/extra' not in client.channels)
    finally:
        node.destroy_node()


@pytest.mark.graph
def test_run_with_the_bridge_follows_the_same_trajectory():
    sc = load_scenario('paper_step').replace(duration_s=5.0)
    runs = []
    for foxglove in (None, ('127.0.0.1', 0)):
        ctx = Context()
        rclpy.init(context=ctx)
        try:
            runs.append(run_scenario(sc, context=ctx, foxglove=foxglove))
        finally:
            rclpy.try_shutdown(context=ctx)
    assert runs[0].x.shape == runs[1].x.shape == (501,)
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].n, runs[1].n)


@pytest.mark.graph
@pytest.mark.parametrize('max_rate_hz', [50.0, 0.0])
def test_max_rate_thins_the_live_view_only(max_rate_hz):
    # a burst far over the rate: the client gets at most the rate over the burst's wall time
    # (after a burst allowance), a ROS subscriber every one; 0 forwards every message
    from auv_msgs_util.foxglove_bridge import FoxgloveBridge
    from auv_msgs_util.foxglove_channels import BURST_S
    from rclpy.executors import SingleThreadedExecutor
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('burst', context=ctx)
        pub = node.create_publisher(String, '/burst', 1000)
        heard: list[bytes] = []
        node.create_subscription(String, '/burst', heard.append, 1000, raw=True)
        bridge = FoxgloveBridge(port=0, context=ctx, max_rate_hz=max_rate_hz)
        assert bridge.max_rate_hz == max_rate_hz
        bridge.tap(pub)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        executor.add_node(bridge)
        deadline = time.monotonic() + 20.0
        while '/burst' not in bridge.served_topics() and time.monotonic() < deadline:
            bridge.discover_now()
            executor.spin_once(timeout_sec=0.05)
        with connect(f'ws://127.0.0.1:{bridge.port}', subprotocols=SUBPROTOCOLS,
                     max_size=None) as ws:
            client = Client(ws)
            client.pump(lambda: '/burst' in client.channels)
            client.send(op='subscribe', subscriptions=[
                {'id': 3, 'channelId': client.channels['/burst']['id']}])
            while bridge.subscribed_topics() != [] or not bridge._any_client:
                executor.spin_once(timeout_sec=0.02)
                assert time.monotonic() < deadline
            t0 = time.monotonic()
            for k in range(400):
                pub.publish(String(data=f'm{k}'))
            elapsed = time.monotonic() - t0
            while len(heard) < 400 and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            frames = lambda: [f for f in client.binary if f[0] == 1]  # noqa: E731
            expected = 400 if max_rate_hz == 0 else None
            client.pump(lambda: len(frames()) >= (expected or 1))
            try:                         # and whatever else was forwarded
                while True:
                    frame = ws.recv(timeout=0.2)
                    if isinstance(frame, bytes):
                        client.binary.append(frame)
            except TimeoutError:
                pass
        assert len(heard) == 400
        got = [deserialize_message(f[_MSG.size:], String).data for f in frames()]
        assert got[0] == 'm0'
        if max_rate_hz == 0:
            assert got == [f'm{k}' for k in range(400)]
        else:
            # a token bucket: a burst of BURST_S of the rate at once, then the rate
            assert len(got) <= max(1, BURST_S * max_rate_hz) + elapsed * max_rate_hz + 1, (
                len(got), elapsed)
            assert got == sorted(got, key=lambda m: int(m[1:]))
        bridge.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.pure
def test_parameter_names_and_addresses():
    assert split_parameter_name('/ns/node.a.b') == ('/ns/node', 'a.b')
    for bad in ('node.x', '/node', '/.x', '/node.'):
        with pytest.raises(ValueError, match="must be '/NODE.PARAM'"):
            split_parameter_name(bad)
    assert is_loopback('127.0.0.1') and is_loopback('::1') and is_loopback('localhost')
    assert not is_loopback('0.0.0.0') and not is_loopback('192.168.1.2')


def _bridge_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'auv_msgs_util.foxglove_bridge', *args],
                          capture_output=True, text=True, timeout=60, env=dict(os.environ))


@pytest.mark.process
def test_cli_help_and_bad_port():
    helped = _bridge_cli('--help')
    assert helped.returncode == 0
    assert 'Foxglove WebSocket' in helped.stdout and '127.0.0.1' in helped.stdout
    bad = _bridge_cli('--port', '70000')
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1] == (
        'foxglove_bridge: error: --port = 70000 is not allowed: must be in [0, 65535] '
        '(0 = any free port)')
    bad = _bridge_cli('--max-rate', 'nan')
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1] == (
        'foxglove_bridge: error: --max-rate = nan is not allowed: must be >= 0 Hz '
        '(0: every message)')


def _layout() -> dict[str, Any]:
    path = Path(__file__).resolve().parents[1] / 'docs' / 'foxglove_layout.json'
    return json.loads(path.read_text())


def _leaves(tree: Any) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    return _leaves(tree['first']) + _leaves(tree['second'])


@pytest.mark.pure
def test_shipped_layout_plots_fields_the_graph_publishes():
    from auv_msgs_util.recorder import import_message_type
    from auv_sonar_servo.sliding_mode_controller_node import STATE_NAMES
    layout = _layout()
    assert sorted(_leaves(layout['layout'])) == sorted(layout['configById'])
    script = layout['userNodes']['servo_view']['sourceCode']
    inputs = json.loads(re.search(r'export const inputs = (\[.*?\]);', script).group(1))
    assert set(inputs) <= set(GRAPH_TOPICS)
    script_fields = set(re.findall(r'^  (\w+): number;', script, re.M))
    assert script_fields == {'position', 'setpoint', 'truth', 'band_lo', 'band_hi', 'nis'}
    types = {'/thruster/command': 'sensor_msgs/msg/JointState',
             '/controller/state': 'sensor_msgs/msg/JointState'}
    plotted = set()
    for key, cfg in layout['configById'].items():
        for p in cfg.get('paths', []):
            topic, _, fields = p['value'].partition('.')
            plotted.add(topic)
            if topic == '/studio_script/servo_view':
                assert fields in script_fields
                continue
            assert topic in GRAPH_TOPICS
            msg = import_message_type(types[topic])()
            name, index = re.fullmatch(r'(\w+)\[(\d+)\]', fields).groups()
            assert hasattr(msg, name)
            if topic == '/controller/state':   # the label names the state value plotted
                assert p['label'].split(' [')[0].replace(' ', '_') == STATE_NAMES[int(index)]
    assert plotted == {'/studio_script/servo_view', '/thruster/command', '/controller/state'}
    assert any(k.startswith('Parameters!') for k in layout['configById'])


@pytest.mark.graph
def test_live_view_serves_namespaced_vehicles_and_their_parameters():
    """Two vehicles (/auv1, /auv2): each one's topics are channels and each one's parameters
    are named and set under its namespace (issue 17: the live view under a namespace)."""
    ctx = Context()
    rclpy.init(context=ctx)
    graph = Graph(load_scenario('paper_step'), context=ctx, foxglove=('127.0.0.1', 0),
                  vehicles=2)
    stop = threading.Event()

    def spin() -> None:      # serves the parameter services the bridge calls
        while not stop.is_set():
            graph.executor.spin_once(timeout_sec=0.01)

    thread = threading.Thread(target=spin, daemon=True)
    try:
        bridge = graph.bridge
        wanted = {'/auv1/range_estimate', '/auv2/range_estimate', '/auv2/thruster/command'}
        graph.spin_until(lambda: wanted <= set(bridge.served_topics()) or bridge.discover_now(),
                         'the bridge to see both vehicles', timeout_s=20.0)
        thread.start()
        with connect(f'ws://127.0.0.1:{bridge.port}', subprotocols=SUBPROTOCOLS,
                     max_size=None) as ws:
            client = Client(ws)
            client.pump(lambda: wanted <= set(client.channels), timeout_s=20.0)
            assert client.channels['/auv2/range_estimate']['schemaName'] == \
                'nav_msgs/msg/Odometry'
            name = '/auv2/sliding_mode_controller.lambda2'
            reply = client.set_parameter(name, 0.5, 'ns')
            assert reply['parameters'] == [{'name': name, 'type': 'float64', 'value': 0.5}]
        ctl2 = next(n for key, n in graph.nodes.items()
                    if key.endswith('sliding_mode_controller') and 'auv2' in key)
        ctl1 = next(n for key, n in graph.nodes.items()
                    if key.endswith('sliding_mode_controller') and 'auv1' in key)
        assert ctl2.get_parameter('lambda2').value == 0.5
        assert ctl1.get_parameter('lambda2').value == 1.0     # the other vehicle untouched
    finally:
        stop.set()
        if thread.is_alive():
            thread.join(timeout=10)
        graph.close()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.pure
def test_run_bad_foxglove_max_rate_is_one_line_exit_2(tmp_path, capsys):
    from auv_plant_sim import cli
    assert cli.main(['run', '--foxglove', '--foxglove-max-rate', '-1', '--no-record',
                     '--out', str(tmp_path / 'r')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--foxglove-max-rate = -1.0 is not allowed' in err[0], err
    assert not (tmp_path / 'r').exists()
