"""rosbag2 MCAP writer/reader/repair, checked against independent readers (no ROS graph)."""

from __future__ import annotations

import os
import random
import shutil
import sys
from pathlib import Path

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import pytest
import yaml
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import Odometry
from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Range

from auv_msgs_util.rosbag2_mcap import (BagError, Rosbag2Writer, iter_messages,
                                        message_definition, msg_dependencies,
                                        qos_profile_to_yaml, qos_profiles_from_yaml,
                                        read_bag_info, repair_bag)
from disk_helpers import full_disk_writer

pytestmark = pytest.mark.pure

T0 = 1_700_000_000_000_000_000  # a fixed epoch time [ns]
RANGE_HASH = 'RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a'
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _range(i: int) -> Range:
    m = Range()
    m.header.stamp.sec, m.header.stamp.nanosec = 1000 + i, 7 * i
    m.header.frame_id = 'sonar'
    m.radiation_type = Range.ULTRASOUND
    m.field_of_view, m.min_range, m.max_range = 0.1, 0.5, 30.0
    m.range = 0.25 * i
    return m


def _odom(i: int) -> Odometry:
    m = Odometry()
    m.header.frame_id, m.child_frame_id = 'odom', 'base_link'
    m.pose.pose.position.x = 0.5 * i
    m.twist.twist.linear.x = 1.0 + i
    m.pose.covariance[0] = float(i)
    return m


def _write_bag(bag: Path, n_range: int = 50, n_odom: int = 20, **kw) -> Path:
    with Rosbag2Writer(bag, **kw) as w:
        w.add_topic('/sonar/range', 'sensor_msgs/msg/Range',
                    qos_profiles_yaml=qos_profile_to_yaml([QoSProfile(depth=10)]),
                    type_hash=RANGE_HASH)
        w.add_topic('/odom', 'nav_msgs/msg/Odometry',
                    qos_profiles_yaml=qos_profile_to_yaml([qos_profile_sensor_data]))
        for i in range(max(n_range, n_odom)):
            if i < n_range:
                w.write('/sonar/range', serialize_message(_range(i)), T0 + i * 10_000_000,
                        T0 + i * 10_000_000 - 1000)
            if i < n_odom:
                w.write('/odom', serialize_message(_odom(i)), T0 + i * 10_000_000 + 5,
                        T0 + i * 10_000_000)
    return bag


@pytest.fixture()
def bag(tmp_path: Path) -> Path:
    return _write_bag(tmp_path / 'bag')


# ---------------------------------------------------------------- message definitions
def test_message_definition_range_matches_rosbag2_layout() -> None:
    text = message_definition('sensor_msgs/msg/Range')
    share = Path(sys.prefix) / 'share'
    parts = text.split('\n' + '=' * 80 + '\n')
    assert parts[0] == (share / 'sensor_msgs/msg/Range.msg').read_text()
    assert parts[1] == 'MSG: std_msgs/Header\n' + (share / 'std_msgs/msg/Header.msg').read_text()
    assert parts[2] == ('MSG: builtin_interfaces/Time\n'
                        + (share / 'builtin_interfaces/msg/Time.msg').read_text())
    assert len(parts) == 3


def test_message_definition_dedups_depth_first() -> None:
    text = message_definition('nav_msgs/msg/Odometry')
    names = [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]
    assert len(names) == len(set(names))
    assert names == ['geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose',
                     'geometry_msgs/Point', 'geometry_msgs/Quaternion',
                     'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist',
                     'geometry_msgs/Vector3', 'std_msgs/Header', 'builtin_interfaces/Time']


def test_message_definition_syntax_cases(tmp_path: Path, monkeypatch) -> None:
    msgdir = tmp_path / 'share' / 'demo_msgs' / 'msg'
    msgdir.mkdir(parents=True)
    (msgdir / 'Outer.msg').write_text(
        '# comment line\n'
        'Header header  # becomes std_msgs/Header\n'
        'uint8 MODE_A=1\n'
        'string NAME="x # not a comment"\n'
        'Inner[] inners\n'
        'Inner[3] fixed\n'
        'demo_msgs/Inner[<=4] bounded\n'
        'string<=8 short_name\n'
        'string<=8[<=2] names\n'
        'float64 gain 0.5\n'
        'int32[] values [1, 2]\n'
        '   \n')
    (msgdir / 'Inner.msg').write_text('builtin_interfaces/msg/Duration dt\nfloat32 x\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{tmp_path}{os.pathsep}{sys.prefix}')
    assert msg_dependencies((msgdir / 'Outer.msg').read_text(), 'demo_msgs') == [
        'demo_msgs/Inner', 'std_msgs/Header']
    text = message_definition('demo_msgs/msg/Outer')
    names = [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]
    assert names == ['demo_msgs/Inner', 'builtin_interfaces/Duration', 'std_msgs/Header',
                     'builtin_interfaces/Time']
    with pytest.raises(BagError, match='no definition demo_msgs/msg/Missing.msg'):
        message_definition('demo_msgs/msg/Missing')
    with pytest.raises(BagError, match='not of the form'):
        message_definition('nonsense')


# ---------------------------------------------------------------- QoS YAML
def test_qos_yaml_is_rosbag2_jazzy_format() -> None:
    prof = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
    text = qos_profile_to_yaml([prof])
    assert text == ('- history: keep_last\n  depth: 7\n  reliability: best_effort\n'
                    '  durability: transient_local\n  deadline:\n    sec: 0\n    nsec: 0\n'
                    '  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: system_default\n'
                    '  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
                    '  avoid_ros_namespace_conventions: false')
    (q,) = parse_qos(text)  # rosbags' independent parser
    assert (q.history.name, q.depth, q.reliability.name, q.durability.name) == (
        'KEEP_LAST', 7, 'BEST_EFFORT', 'TRANSIENT_LOCAL')
    # Dicts with v8 integer policies and ns durations round-trip to the same text.
    assert qos_profile_to_yaml(qos_profiles_from_yaml(text)) == text
    infinite = qos_profile_to_yaml([{'history': 3, 'depth': 0, 'reliability': 1,
                                     'durability': 2, 'deadline': 2**63 - 1,
                                     'lifespan': 2**63 - 1, 'liveliness': 1,
                                     'liveliness_lease_duration': 2**63 - 1}])
    assert 'history: unknown' in infinite and 'sec: 9223372036\n    nsec: 854775807' in infinite
    assert qos_profile_to_yaml([]) == '[]'


# ---------------------------------------------------------------- round trip
def test_bag_layout_and_mcap_records(bag: Path) -> None:
    assert sorted(p.name for p in bag.iterdir()) == ['bag_0.mcap', 'metadata.yaml']
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == 70
    assert meta['relative_file_paths'] == ['bag_0.mcap']
    assert meta['files'][0]['message_count'] == 70
    assert meta['starting_time']['nanoseconds_since_epoch'] == T0
    assert meta['duration']['nanoseconds'] == 49 * 10_000_000
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    assert counts == {'/sonar/range': 50, '/odom': 20}
    with open(bag / 'bag_0.mcap', 'rb') as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == 70
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        chans = {c.topic: c for c in summary.channels.values()}
        assert chans['/sonar/range'].message_encoding == 'cdr'
        assert chans['/sonar/range'].metadata['topic_type_hash'] == RANGE_HASH
        assert 'reliability: reliable' in chans['/sonar/range'].metadata['offered_qos_profiles']
        assert {ci.compression for ci in summary.chunk_indexes} == {'zstd'}
        (md,) = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        inner = yaml.safe_load(md.metadata['serialized_metadata'])
        assert inner['message_count'] == 70 and inner['ros_distro'] == 'jazzy'


def test_mcap_ros2_reader_decodes_values(bag: Path) -> None:
    got = [(m.channel.topic, m.ros_msg) for m in read_ros2_messages(str(bag / 'bag_0.mcap'))]
    ranges = [msg.range for topic, msg in got if topic == '/sonar/range']
    odoms = [msg.pose.pose.position.x for topic, msg in got if topic == '/odom']
    assert ranges == [0.25 * i for i in range(50)]
    assert odoms == [0.5 * i for i in range(20)]


def test_rosbags_reader_accepts_bag(bag: Path) -> None:
    with Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns['/sonar/range'].msgtype == 'sensor_msgs/msg/Range'
        assert conns['/sonar/range'].msgcount == 50 and conns['/odom'].msgcount == 20
        assert conns['/odom'].ext.offered_qos_profiles[0].reliability.name == 'BEST_EFFORT'
        assert reader.message_count == 70
        rows = [(c.topic, t, TYPESTORE.deserialize_cdr(raw, c.msgtype))
                for c, t, raw in reader.messages()]
    rng = [(t, m) for topic, t, m in rows if topic == '/sonar/range']
    assert [m.range for _, m in rng] == [0.25 * i for i in range(50)]
    assert [m.header.stamp.sec for _, m in rng] == [1000 + i for i in range(50)]
    assert [t for t, _ in rng] == [T0 + i * 10_000_000 for i in range(50)]
    odo = [m for topic, _, m in rows if topic == '/odom']
    assert [m.child_frame_id for m in odo] == ['base_link'] * 20
    assert [m.twist.twist.linear.x for m in odo] == [1.0 + i for i in range(20)]


def test_own_reader_info_and_order(bag: Path) -> None:
    info = read_bag_info(bag)
    assert info.complete and info.message_count == 70
    assert {k: v.message_count for k, v in info.topics.items()} == {'/sonar/range': 50,
                                                                     '/odom': 20}
    assert info.topics['/sonar/range'].type_name == 'sensor_msgs/msg/Range'
    assert info.start_ns == T0 and info.end_ns == T0 + 49 * 10_000_000
    msgs = list(iter_messages(bag))
    assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)
    rng = list(iter_messages(bag, topics=['/sonar/range']))
    assert [m.data for m in rng] == [bytes(serialize_message(_range(i))) for i in range(50)]
    assert all(m.publish_time_ns == m.log_time_ns - 1000 for m in rng)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**12), st.binary(min_size=4, max_size=64)),
                max_size=60))
def test_iter_messages_is_log_time_sorted_round_trip(tmp_path_factory, rows) -> None:
    bag = tmp_path_factory.mktemp('h') / 'bag'
    with Rosbag2Writer(bag, chunk_size=256) as w:
        w.add_topic('/raw', 'std_msgs/msg/String', schema_text='string data')
        for t, data in rows:
            w.write('/raw', data, T0 + t, T0)
    expected = sorted(((T0 + t, i, d) for i, (t, d) in enumerate(rows)))
    assert [(m.log_time_ns, m.data) for m in iter_messages(bag)] == [
        (t, d) for t, _, d in expected]


# ---------------------------------------------------------------- durability and repair
def test_flushed_prefix_is_repairable(tmp_path: Path) -> None:
    bag = tmp_path / 'live'
    w = Rosbag2Writer(bag, flush_period_s=1e9)
    w.add_topic('/sonar/range', 'sensor_msgs/msg/Range', type_hash=RANGE_HASH)
    for i in range(30):
        w.write('/sonar/range', serialize_message(_range(i)), T0 + i, T0 + i)
    w.flush()
    for i in range(30, 40):  # buffered, not flushed: lost in a crash
        w.write('/sonar/range', serialize_message(_range(i)), T0 + i, T0 + i)
    crashed = tmp_path / 'crashed'
    crashed.mkdir()
    shutil.copy(bag / 'live_0.mcap', crashed / 'live_0.mcap')  # what a SIGKILL leaves
    w.close()
    with pytest.raises(BagError, match='truncated'):
        read_bag_info(crashed / 'live_0.mcap')
    report = repair_bag(crashed)
    assert not report.was_complete and report.messages_recovered == 30
    with Reader(crashed) as reader:
        vals = [TYPESTORE.deserialize_cdr(raw, c.msgtype).range
                for c, _, raw in reader.messages()]
    assert vals == [0.25 * i for i in range(30)]
    assert read_bag_info(crashed).topics['/sonar/range'].type_hash == RANGE_HASH
    assert repair_bag(crashed).was_complete  # idempotent


def test_periodic_flush_reaches_disk(tmp_path: Path, monkeypatch) -> None:
    import auv_msgs_util.bag_writer as mod
    now = [0.0]
    monkeypatch.setattr(mod.time, 'monotonic', lambda: now[0])
    w = Rosbag2Writer(tmp_path / 'b', flush_period_s=1.0)
    w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
    size0 = (tmp_path / 'b' / 'b_0.mcap').stat().st_size
    w.write('/x', b'\0\1\0\0abcd', T0, T0)
    assert (tmp_path / 'b' / 'b_0.mcap').stat().st_size == size0
    now[0] = 1.01
    w.write('/x', b'\0\1\0\0abcd', T0 + 1, T0 + 1)
    assert (tmp_path / 'b' / 'b_0.mcap').stat().st_size > size0
    w.close()


def test_every_truncation_repairs_to_a_prefix(tmp_path: Path) -> None:
    src = tmp_path / 'src'
    with Rosbag2Writer(src, chunk_size=200) as w:
        w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
        for i in range(40):
            w.write('/x', bytes([0, 1, 0, 0]) + i.to_bytes(4, 'little'), T0 + i, T0 + i)
    data = (src / 'src_0.mcap').read_bytes()
    last = -1
    for cut in range(0, len(data), 7):
        d = tmp_path / f'cut{cut}'
        d.mkdir()
        (d / 'c_0.mcap').write_bytes(data[:cut])
        try:
            report = repair_bag(d)
        except BagError as exc:
            assert cut < 60 and str(exc).count('\n') == 0  # header not even complete
            continue
        got = [m.data[4:] for m in iter_messages(d)]
        assert got == [i.to_bytes(4, 'little') for i in range(len(got))]
        assert report.messages_recovered == len(got) >= last
        last = len(got)
    assert last == 40


# ---------------------------------------------------------------- corrupt input
def _assert_bag_error(path: Path) -> None:
    with pytest.raises(BagError) as ei:
        read_bag_info(path)
    assert '\n' not in str(ei.value)
    with pytest.raises(BagError):
        list(iter_messages(path))


def test_truncated_bitflipped_random_inputs_raise_bag_error(bag: Path, tmp_path: Path) -> None:
    data = (bag / 'bag_0.mcap').read_bytes()
    rng = random.Random(1234)
    bad = tmp_path / 'bad.mcap'
    for cut in sorted(rng.sample(range(1, len(data)), 60)):
        bad.write_bytes(data[:cut])
        _assert_bag_error(bad)
    for pos in list(range(0, len(data), max(1, len(data) // 400))) + [len(data) - 1]:
        flipped = bytearray(data)
        flipped[pos] ^= 1 << rng.randrange(8)
        bad.write_bytes(bytes(flipped))
        _assert_bag_error(bad)
    for n in (0, 5, 100, 5000):
        bad.write_bytes(bytes(rng.randrange(256) for _ in range(n)))
        _assert_bag_error(bad)
    bad.write_bytes(b'\x89MCAP0\r\n' + bytes(rng.randrange(256) for _ in range(3000)))
    _assert_bag_error(bad)
    _assert_bag_error(tmp_path / 'does-not-exist')
    bad.write_bytes(b'not an mcap file at all')
    with pytest.raises(BagError, match='not an MCAP file'):
        repair_bag(bad)


# ---------------------------------------------------------------- write errors
def test_unwritable_path_raises_one_line_bag_error(tmp_path: Path) -> None:
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    for target in (blocker / 'bag', Path('/proc/no/such/bag')):
        with pytest.raises(BagError) as ei:
            Rosbag2Writer(target)
        assert '\n' not in str(ei.value) and str(target) in str(ei.value)
    with pytest.raises(BagError, match='not empty'):
        Rosbag2Writer(tmp_path)


def test_disk_full_stops_cleanly_and_keeps_flushed_data(tmp_path: Path) -> None:
    w = full_disk_writer(6000)(tmp_path / 'full', flush_period_s=1e9, compression='none')
    w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
    written = 0
    with pytest.raises(BagError, match='disk full') as ei:
        for i in range(10_000):
            w.write('/x', bytes([0, 1, 0, 0]) + i.to_bytes(4, 'little') + bytes(92), T0 + i)
            written += 1
            if i % 10 == 9:
                w.flush()
    assert '\n' not in str(ei.value)
    with pytest.raises(BagError, match='disk full'):
        w.write('/x', b'\0\1\0\0', T0)
    w.close()  # does not raise again
    repair_bag(tmp_path / 'full')
    got = [m.data[4:8] for m in iter_messages(tmp_path / 'full')]
    assert 0 < len(got) <= written and len(got) % 10 == 0
    assert got == [i.to_bytes(4, 'little') for i in range(len(got))]
