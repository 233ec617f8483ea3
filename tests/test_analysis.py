"""auv-servo analyze / reestimate / bag: metrics vs the run's own, independent decode, errors."""

import json
import math
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context

from auv_msgs_util.bag_common import BagError
from auv_msgs_util.cdr import decode_joint_state, decode_odometry, decode_range
from auv_plant_sim.analysis.cli import analyze_bag
from auv_msgs_util.rosbag2_mcap import iter_messages
from auv_plant_sim.cli import main

pytestmark = pytest.mark.graph


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory):
    from auv_plant_sim.scenario.model import load_scenario
    from scenario_helpers import run_graph
    tmp = tmp_path_factory.mktemp('analysis')
    result = run_graph(load_scenario('paper_step').replace(duration_s=20.0), tmp / 'bag')
    return tmp, tmp / 'bag', result


@pytest.fixture(scope='module')
def analyzed(run_bag):
    tmp, bag, _ = run_bag
    return analyze_bag(bag, out_dir=tmp / 'ana'), tmp / 'ana'


def test_cdr_decoders_match_deserialize(run_bag):
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState, Range
    seen = set()
    for m in iter_messages(run_bag[1]):
        if m.type_name == 'sensor_msgs/msg/Range':
            r = deserialize_message(m.data, Range)
            t, z, rmin, rmax = decode_range(m.data)
            assert (z, rmin, rmax) == (pytest.approx(r.range), pytest.approx(r.min_range),
                                       pytest.approx(r.max_range))
            assert t == pytest.approx(r.header.stamp.sec + r.header.stamp.nanosec * 1e-9)
        elif m.type_name == 'nav_msgs/msg/Odometry':
            o = deserialize_message(m.data, Odometry)
            _, x, v, pc, tc = decode_odometry(m.data)
            assert (x, v, pc, tc) == (o.pose.pose.position.x, o.twist.twist.linear.x,
                                      o.pose.covariance[0], o.twist.covariance[0])
        elif m.type_name == 'sensor_msgs/msg/JointState':
            j = deserialize_message(m.data, JointState)
            _, names, pos, vel = decode_joint_state(m.data)
            assert names == list(j.name) and pos == list(j.position)
            assert vel == list(j.velocity)
        seen.add(m.type_name)
    assert {'sensor_msgs/msg/Range', 'nav_msgs/msg/Odometry', 'sensor_msgs/msg/JointState'} <= seen


def test_metrics_agree_with_run(run_bag, analyzed):
    _, _, result = run_bag
    m, _ = analyzed
    assert m['setpoint_m'] == pytest.approx(float(result.setpoint[-1]))
    assert m['target_position_m'] == pytest.approx(5.048, abs=0.01)
    assert m['final_error_m'] == pytest.approx(result.metrics['final_error_m'], abs=0.02)
    assert m['overshoot_m'] == pytest.approx(result.metrics['overshoot_m'], abs=0.02)
    assert m['iae_m_s'] == pytest.approx(result.metrics['iae_m_s'], rel=0.05)
    assert m['late_propeller_std_rad_s'] == pytest.approx(
        result.metrics['late_propeller_std_rad_s'], rel=0.1)
    counts = result.metrics['estimator_counts']
    assert m['sonar']['rejected'] <= counts['rejected']
    assert m['sonar']['invalid_nonfinite'] == 0
    assert m['failsafe_time_s'] < 1.0
    assert 0.0 < m['estimate_rmse_m'] < 0.2
    assert m['estimate_rmse_m'] < m['estimate_max_abs_error_m'] < 1.0
    assert m['estimator']['velocity_rmse_m_s'] > 0.0
    # truth at its own stamps, the run's at every plant tick; the commands in the bag are the
    # run's control ticks, the limit the controller's diagnostics report
    assert m['min_range_m'] == pytest.approx(result.metrics['min_range_m'], abs=0.01)
    assert m['min_range_m'] == pytest.approx(-np.max(result.x), abs=0.01)
    assert 0.0 < result.metrics['saturation_fraction'] < 1.0      # the step saturates at first
    assert m['saturation_fraction'] == pytest.approx(result.metrics['saturation_fraction'],
                                                     abs=0.01)


def test_metrics_agree_with_rosbags_decode(run_bag, analyzed):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    m, _ = analyzed
    ts = get_typestore(Stores.ROS2_JAZZY)
    truth_t, truth_x, est_t, est_x = [], [], [], []
    with Reader(run_bag[1]) as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic in ('/truth/odom', '/range_estimate'):
                msg = ts.deserialize_cdr(raw, conn.msgtype)
                st = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                (truth_t if conn.topic == '/truth/odom' else est_t).append(st)
                (truth_x if conn.topic == '/truth/odom' else est_x).append(
                    msg.pose.pose.position.x)
    tp = m['target_position_m']
    assert m['final_position_m'] == pytest.approx(truth_x[int(np.argmax(truth_t))] - tp)
    tx = np.interp(est_t, truth_t, truth_x) - tp
    rmse = math.sqrt(float(np.mean((np.asarray(est_x) - tx) ** 2)))
    assert m['estimate_rmse_m'] == pytest.approx(rmse, rel=1e-6)
    worst = float(np.max(np.abs(np.asarray(est_x) - tx)))
    assert m['estimate_max_abs_error_m'] == pytest.approx(worst, rel=1e-6)
    assert m['min_range_m'] == pytest.approx(-(max(truth_x) - tp), rel=1e-9)
    assert m['estimator']['samples'] == len(est_t)


def test_pngs_and_metrics_json(analyzed):
    _, out = analyzed
    doc = json.loads((out / 'metrics.json').read_text())
    assert len(doc['bags']) == 1
    for name in ('position', 'propeller', 'sliding_surface', 'estimate', 'nis'):
        data = (out / f'{name}.png').read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000
        w, h = struct.unpack('>II', data[16:24])
        assert w > 400 and h > 300


def test_compare_and_reestimate(run_bag, analyzed, capsys):
    tmp, bag, _ = run_bag
    m, _ = analyzed
    slow = tmp / 'slow'
    assert main(['reestimate', str(bag), '--set', 'process_noise=0.001',
                 '--out', str(slow)]) == 0
    out = capsys.readouterr().out
    assert 'accepted/rejected/invalid' in out and 'position RMSE' in out
    out_dir = tmp / 'cmp'
    assert main(['analyze', str(bag), '--compare', str(slow), '--out', str(out_dir)]) == 0
    doc = json.loads((out_dir / 'metrics.json').read_text())
    # compared bags are named by their run folders (DIR of DIR/bag)
    assert [b['bag'] for b in doc['bags']] == [bag.parent.name, 'slow']
    assert doc['bags'][1]['estimate_rmse_m'] > m['estimate_rmse_m']
    assert (out_dir / 'estimate.png').stat().st_size > 10_000


def test_reestimate_params_file_matches_original(run_bag, tmp_path, capsys):
    _, bag, _ = run_bag
    cfg = Path(__file__).parents[1] / 'src/auv_sonar_servo/config/range_estimator.yaml'
    assert main(['reestimate', str(bag), '--params', str(cfg), '--out',
                 str(tmp_path / 'same')]) == 0
    a = analyze_bag(bag)
    b = analyze_bag(tmp_path / 'same')
    assert b['estimate_rmse_m'] == pytest.approx(a['estimate_rmse_m'], rel=0.1)


@pytest.mark.parametrize('arg', ['process_noise=-1', 'process_noise=abc', 'bogus=1', 'novalue'])
def test_reestimate_rejects_bad_set(run_bag, tmp_path, capsys, arg):
    rc = main(['reestimate', str(run_bag[1]), '--set', arg, '--out', str(tmp_path / 'x')])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    if arg == 'process_noise=-1':
        assert 'process_noise' in err
    assert not (tmp_path / 'x').exists()


def test_bag_info_and_repair_truncated(run_bag, tmp_path, capsys):
    _, bag, _ = run_bag
    assert main(['bag', 'info', str(bag)]) == 0
    out = capsys.readouterr().out
    assert '/sonar/range' in out and 'sensor_msgs/msg/Range' in out and 'duration' in out
    broken = tmp_path / 'broken'
    broken.mkdir()
    src = next(bag.glob('*.mcap'))
    data = src.read_bytes()
    (broken / src.name).write_bytes(data[:int(len(data) * 0.6)])
    assert main(['analyze', str(broken), '--out', str(tmp_path / 'a0')]) == 2
    capsys.readouterr()
    assert main(['bag', 'repair', str(broken)]) == 0
    out = capsys.readouterr().out
    recovered = int(out.split(' messages')[0].rsplit(' ', 1)[-1])
    assert recovered > 0
    m = analyze_bag(broken, out_dir=tmp_path / 'a1')
    assert m['message_count'] == recovered and m['estimator']['samples'] > 0


def _corrupt_inputs(bag: Path, tmp: Path) -> dict[str, Path]:
    src = next(bag.glob('*.mcap'))
    data = bytearray(src.read_bytes())
    out = {}
    for name in ('truncated', 'bitflip', 'random', 'empty'):
        d = tmp / name
        d.mkdir()
        out[name] = d
    (out['truncated'] / src.name).write_bytes(bytes(data[:len(data) // 2]))
    shutil.copy(bag / 'metadata.yaml', out['truncated'] / 'metadata.yaml')
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0x10
    (out['bitflip'] / src.name).write_bytes(bytes(flipped))
    shutil.copy(bag / 'metadata.yaml', out['bitflip'] / 'metadata.yaml')
    (out['random'] / 'x_0.mcap').write_bytes(os.urandom(5000))
    (out['empty'] / 'x_0.mcap').write_bytes(b'')
    out['missing'] = tmp / 'does-not-exist'
    out['file'] = out['random'] / 'x_0.mcap'
    return out


@pytest.mark.parametrize('kind', ['truncated', 'bitflip', 'random', 'empty', 'missing', 'file'])
def test_bad_inputs_one_line_errors(run_bag, tmp_path, capsys, kind):
    bad = _corrupt_inputs(run_bag[1], tmp_path)[kind]
    commands = [['analyze', str(bad), '--out', str(tmp_path / 'o')],
                ['reestimate', str(bad), '--out', str(tmp_path / 'r')],
                ['bag', 'info', str(bad)]]
    if kind not in ('truncated', 'bitflip'):  # repair recovers the intact prefix of these
        commands.append(['bag', 'repair', str(bad)])
    for cmd in commands:
        rc = main(cmd)
        err = capsys.readouterr().err
        assert rc != 0, (cmd, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('auv-servo: error:'), (cmd, err)
        assert 'Traceback' not in err


def test_bitflip_in_every_region_is_detected(run_bag, tmp_path):
    src = next(run_bag[1].glob('*.mcap'))
    data = src.read_bytes()
    for frac in (0.05, 0.25, 0.5, 0.75, 0.95, 0.999):
        d = tmp_path / f'f{frac}'
        d.mkdir()
        b = bytearray(data)
        b[int(len(b) * frac)] ^= 0x01
        (d / 'x.mcap').write_bytes(bytes(b))
        with pytest.raises(ValueError):
            try:
                analyze_bag(d / 'x.mcap')
            except BagError as exc:
                raise ValueError(str(exc)) from None


def _trimmed_copy(bag, out, skip_s, drop=()):
    """A bag holding only the messages after the first ``skip_s`` seconds: what a recorder
    started while the nodes were already running would hold (without the ``drop`` topics)."""
    from auv_msgs_util.rosbag2_mcap import Rosbag2Writer, read_bag_info
    info = read_bag_info(bag)
    messages = list(iter_messages(bag))
    t0 = min(m.log_time_ns for m in messages) + int(skip_s * 1e9)
    writer = Rosbag2Writer(out)
    for topic, ti in info.topics.items():
        if topic not in drop:
            writer.add_topic(topic, ti.type_name, schema_text=ti.schema_text or None,
                             qos_profiles_yaml=ti.offered_qos_profiles, type_hash=ti.type_hash)
    for m in messages:
        if m.log_time_ns >= t0 and m.topic not in drop:
            writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
    writer.close()
    return out


def test_sonar_counts_are_the_bags_own_when_recording_started_late(run_bag, tmp_path, capsys):
    _, bag, result = run_bag
    late = _trimmed_copy(bag, tmp_path / 'late', 10.0)
    m = analyze_bag(late)['sonar']
    in_bag = m['returns_in_bag']
    assert 150 < in_bag < 250                      # 10 s of the 20 s run at 20 Hz
    # the counts are those of the estimator's statuses recorded in the bag: one per return
    assert m['counts_source'] == 'range_estimator/return_status'
    assert abs(m['returns'] - in_bag) <= 1        # a return and its status at the cut
    assert m['returns'] == m['accepted'] + m['rejected'] + m['invalid'] + m['reacquired']
    # the node's own counters cover all 20 s (~400 returns)
    assert m['node_total_accepted'] > m['returns']
    full = analyze_bag(bag)['sonar']
    assert {k: full[k] for k in result.metrics['estimator_counts']} \
        == result.metrics['estimator_counts']
    assert main(['analyze', str(late), '--out', str(tmp_path / 'ana')]) == 0
    assert (f"of {m['returns']} returns the estimator took in (its statuses on "
            f'range_estimator/return_status)') in capsys.readouterr().out


def test_sonar_counts_of_a_bag_without_statuses(run_bag, tmp_path, capsys):
    """A bag recorded without range_estimator/return_status: the /diagnostics counters."""
    _, bag, _ = run_bag
    late = _trimmed_copy(bag, tmp_path / 'late', 10.0, drop=('/range_estimator/return_status',))
    m = analyze_bag(late)['sonar']
    in_bag = m['returns_in_bag']
    assert 150 < in_bag < 250
    assert m['returns'] is None and m['published'] is None    # not known from /diagnostics
    counted = m['accepted'] + m['rejected'] + m['invalid']
    # the bag's counts cannot exceed its returns and miss at most the returns before the
    # first /diagnostics (2 Hz)
    assert in_bag - 2 * 10 <= counted <= in_bag
    assert m['counts_source'].startswith('diagnostics increase from t = ')
    assert main(['analyze', str(late), '--out', str(tmp_path / 'ana')]) == 0
    assert (f'of {in_bag} /sonar/range returns in the bag, non-finite 0 (diagnostics '
            'increase') in capsys.readouterr().out


def test_settling_band_and_time_agree_between_run_and_analyze(run_bag, analyzed):
    _, _, result = run_bag
    m, _ = analyzed
    noise_floor = 2 * 0.1524 / math.sqrt(3)     # paper_step: uniform +-0.1524 m sonar noise
    assert result.metrics['settling_band_m'] == pytest.approx(noise_floor)
    assert m['settling_band_m'] == pytest.approx(noise_floor, rel=1e-6)
    assert 'noise floor' in m['settling_band_rule']
    assert result.metrics['settling_time_s'] < 10.0
    assert m['settling_time_s'] == pytest.approx(result.metrics['settling_time_s'], abs=0.1)


def _param_dump(tmp_path, extra=None):
    """What `ros2 param dump /range_estimator` writes for a node started with the shipped YAML:
    every parameter of the live node, nested on '.' (qos_overrides...), under /range_estimator."""
    import yaml
    from rclpy.parameter import Parameter
    from auv_sonar_servo.range_estimator_node import RangeEstimatorNode
    cfg = yaml.safe_load((Path(__file__).parents[1] / 'config/range_estimator.yaml')
                         .read_text())['/**/range_estimator']['ros__parameters']
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = RangeEstimatorNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in cfg.items()])
        params: dict = {}
        for name, param in sorted(node._parameters.items()):
            *path, leaf = name.split('.')
            d = params
            for part in path:
                d = d.setdefault(part, {})
            d[leaf] = param.value
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    params.update(extra or {})
    dump = tmp_path / 'dump.yaml'
    dump.write_text(yaml.safe_dump({'/range_estimator': {'ros__parameters': params}}))
    return dump, params


def test_reestimate_takes_a_param_dump_of_the_running_node(run_bag, tmp_path, capsys):
    _, bag, _ = run_bag
    dump, params = _param_dump(tmp_path)
    assert {'expected_frame_id', 'use_sim_time', 'frame_id', 'diagnostics_rate_hz',
            'start_type_description_service'} <= set(params)
    assert main(['reestimate', str(bag), '--params', str(dump), '--out',
                 str(tmp_path / 'dumped')]) == 0
    out = capsys.readouterr().out
    ignored = next(line for line in out.splitlines() if line.startswith('ignored'))
    assert 'use_sim_time' in ignored and 'stale_timeout_s' in ignored
    assert 'expected_frame_id' not in ignored       # screening is part of the re-estimation
    assert main(['reestimate', str(bag), '--out', str(tmp_path / 'shipped')]) == 0
    capsys.readouterr()
    a = analyze_bag(tmp_path / 'dumped')['estimator']
    b = analyze_bag(tmp_path / 'shipped')['estimator']
    assert a == b                           # the dump holds the shipped tuning: same estimates


def test_reestimate_rejects_an_undeclared_name_in_a_dump(run_bag, tmp_path, capsys):
    dump, _ = _param_dump(tmp_path, extra={'bogus_gain': 1.0})
    rc = main(['reestimate', str(run_bag[1]), '--params', str(dump), '--out',
               str(tmp_path / 'x')])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "'bogus_gain'" in err
    assert not (tmp_path / 'x').exists()


def test_reestimate_set_starts_from_the_shipped_yaml(run_bag, tmp_path, capsys):
    _, bag, _ = run_bag
    assert main(['reestimate', str(bag), '--set', 'gate_threshold=10.83', '--out',
                 str(tmp_path / 'set')]) == 0
    out = capsys.readouterr().out
    assert 'base: node defaults + ' in out and 'range_estimator.yaml (shipped)' in out
    assert 'measurement_noise=0.00774' in out and 'process_noise=10.0' in out
    cfg = Path(__file__).parents[1] / 'config/range_estimator.yaml'
    assert main(['reestimate', str(bag), '--params', str(cfg), '--out',
                 str(tmp_path / 'yaml')]) == 0
    assert (analyze_bag(tmp_path / 'set')['estimator']
            == analyze_bag(tmp_path / 'yaml')['estimator'])
