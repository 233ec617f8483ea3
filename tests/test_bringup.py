"""The bringup descriptions (auv_sonar_servo.bringup, auv_plant_sim.graph.bringup) and the launch
files generated from them.

``launch`` / ``launch_ros`` are not on PyPI, so the launch files are run here against stand-ins
of the five names they use: each file must declare exactly the description's arguments and
start exactly the nodes the description gives for the argument values.
"""

from __future__ import annotations

import runpy
import sys
import types
from pathlib import Path

import pytest
import yaml

from auv_msgs_util.errors import UserError
from auv_plant_sim.graph import bringup as sim
from auv_sonar_servo import bringup as servo
from tools_loader import load_tool

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
SERVO_FILE = ROOT / 'src' / 'auv_sonar_servo' / servo.SERVO_LAUNCH_FILE[0]
SIM_FILE = ROOT / 'src' / 'auv_plant_sim' / sim.SIM_LAUNCH_FILE[0]


def test_launch_files_are_what_the_descriptions_generate():
    files = load_tool('launch_files').launch_files()
    assert set(files) == {SERVO_FILE, SIM_FILE}
    for path, text in files.items():
        assert path.read_text() == text, f'{path}: run python tools/launch_files.py'
    assert load_tool('launch_files').main(['--check']) == 0


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _fake_launch(monkeypatch, values: dict[str, str]) -> None:
    """Stand-ins for launch, launch.actions, launch.substitutions and launch_ros.actions."""
    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {name: types.ModuleType(name) for name in (
        'launch', 'launch.actions', 'launch.substitutions', 'launch_ros', 'launch_ros.actions')}
    mods['launch'].LaunchDescription = lambda entities: list(entities)
    mods['launch.actions'].DeclareLaunchArgument = type('DeclareLaunchArgument', (_Recorded,), {})
    mods['launch.actions'].OpaqueFunction = type('OpaqueFunction', (_Recorded,), {})
    mods['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
    mods['launch_ros.actions'].Node = type('Node', (_Recorded,), {})
    for name, module in mods.items():
        monkeypatch.setitem(sys.modules, name, module)


def _launch(monkeypatch, path: Path, values: dict[str, str]):
    """Run ``path``'s generate_launch_description with ``values`` on top of the declared
    defaults: the declared (name, default) pairs and the kwargs of each Node started."""
    _fake_launch(monkeypatch, values)
    entities = runpy.run_path(str(path))['generate_launch_description']()
    declared = [(e.args[0], e.kwargs['default_value']) for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument']
    (opaque,) = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    context = dict(declared) | values
    nodes = opaque.kwargs['function'](context)
    return declared, [n.kwargs for n in nodes]


def test_servo_launch_file_starts_the_description(monkeypatch, tmp_path):
    extra = tmp_path / 'mine.yaml'
    extra.write_text('/**/sliding_mode_controller:\n  ros__parameters:\n    eta: 0.5\n')
    declared, nodes = _launch(monkeypatch, SERVO_FILE, {'namespace': '/auv7',
                                                        'params_file': str(extra)})
    assert declared == [(a.name, a.default) for a in servo.SERVO_ARGUMENTS]
    expected = servo.servo_nodes('/auv7', [str(extra.resolve())], use_sim_time=False)
    assert nodes == [n.launch_kwargs() for n in expected]
    assert [n['executable'] for n in nodes] == ['range_estimator', 'sliding_mode_controller']
    assert all(n['namespace'] == '/auv7' for n in nodes)
    # shipped file, the user's, then use_sim_time (later ones win)
    for n, exe in zip(nodes, ('range_estimator', 'sliding_mode_controller')):
        assert n['parameters'] == [servo.shipped_params(exe), str(extra.resolve()),
                                   {'use_sim_time': False}]
        assert Path(n['parameters'][0]).is_file()


def test_sim_launch_file_starts_the_description(monkeypatch, tmp_path):
    values = {'vehicles': '3', 'record': 'true', 'bag': str(tmp_path / 'bag')}
    declared, nodes = _launch(monkeypatch, SIM_FILE, values)
    assert declared == [(a.name, a.default) for a in sim.SIM_ARGUMENTS]
    assert nodes == [n.launch_kwargs() for n in sim.sim_nodes(3, record=True,
                                                              record_dir=str(tmp_path / 'bag'))]
    recorder, *vehicles = nodes
    assert recorder['executable'] == 'record'
    assert [n.get('namespace') for n in vehicles] == [f'/auv{i}' for i in (1, 2, 3) for _ in '...']
    clocks = [n['parameters'][-1].get('publish_clock') for n in vehicles
              if n['executable'] == 'plant_sim']
    assert clocks == [True, False, False]          # one /clock: vehicle 1's plant
    # every other node follows it
    assert all(n['parameters'][-1].get('use_sim_time') for n in nodes
               if n['parameters'][-1].get('publish_clock') is not True)


def test_default_launch_is_one_unnamespaced_vehicle(monkeypatch):
    _, nodes = _launch(monkeypatch, SIM_FILE, {})
    assert sorted(n['executable'] for n in nodes) == ['plant_sim', 'range_estimator',
                                                      'sliding_mode_controller']
    assert not any('namespace' in n for n in nodes)


def test_fleet_seeds_follow_the_parameter_files(tmp_path):
    mine = tmp_path / 'plant.yaml'
    mine.write_text('/**/plant_sim:\n  ros__parameters:\n    seed: 40\n')
    plants = [n for n in sim.sim_nodes(3, [str(mine)]) if n.executable == 'plant_sim']
    assert [dict(n.parameters)['seed'] for n in plants] == [40, 41, 42]
    shipped = yaml.safe_load(Path(plants[0].params_files[0]).read_text())
    base = shipped['/**/plant_sim']['ros__parameters']['seed']
    assert [dict(n.parameters)['seed'] for n in
            sim.sim_nodes(2) if n.executable == 'plant_sim'] == [base, base + 1]
    assert 'seed' not in dict(next(n for n in sim.sim_nodes(1)
                                   if n.executable == 'plant_sim').parameters)


def test_recorder_records_every_vehicle_topic_and_the_global_ones():
    recorder = sim.sim_nodes(2, record=True)[0]
    topics = [a for a in recorder.arguments if a.startswith('/')]
    assert '/clock' in topics and '/diagnostics' in topics
    for ns in ('/auv1', '/auv2'):
        assert f'{ns}/thruster/command' in topics and f'{ns}/thruster/wrench' in topics
    assert '-o' not in recorder.arguments       # the recorder's own default folder


def test_command_line_applies_files_before_overrides():
    spec = servo.NodeSpec('p', 'exe', 'node', '/auv2', ('a.yaml', 'b.yaml'),
                          (('use_sim_time', True), ('name', "it's"), ('rate', 2.5)),
                          ('--flag',))
    assert spec.command('/bin/exe') == [
        '/bin/exe', '--flag', '--ros-args', '-r', '__node:=node', '-r', '__ns:=/auv2',
        '--params-file', 'a.yaml', '--params-file', 'b.yaml', '-p', 'use_sim_time:=true',
        '-p', "name:='it''s'", '-p', 'rate:=2.5']
    assert spec.label == 'auv2/node'
    assert yaml.safe_load(servo.ros_value("it's")) == "it's"


@pytest.mark.parametrize('values, field', [
    ({'vehicles': 'two'}, 'vehicles'), ({'vehicles': '0'}, 'vehicles'),
    ({'record': 'yes'}, 'record'), ({'sim_speed': '-1'}, 'sim_speed'),
    ({'params_file': '/nonexistent.yaml'}, 'params_file'),
    ({'vehicles': '2', 'namespace': '/a'}, 'namespace')])
def test_bad_launch_arguments_are_one_line_naming_the_field(values, field):
    with pytest.raises(UserError) as info:
        sim.sim_launch(values)
    assert str(info.value).startswith(f'{field} = ') and '\n' not in str(info.value)


def _setup_kwargs(package: str, monkeypatch) -> dict:
    captured: dict = {}
    fake = types.ModuleType('setuptools')
    fake.setup = lambda **kw: captured.update(kw)
    fake.find_packages = lambda **kw: []
    monkeypatch.setitem(sys.modules, 'setuptools', fake)
    monkeypatch.chdir(ROOT / 'src' / package)
    runpy.run_path('setup.py')
    return captured


@pytest.mark.parametrize('package, launch', [('auv_sonar_servo', SERVO_FILE),
                                             ('auv_plant_sim', SIM_FILE)])
def test_setup_installs_the_launch_file(package, launch, monkeypatch):
    data = dict(_setup_kwargs(package, monkeypatch)['data_files'])
    assert data[f'share/{package}/launch'] == [str(launch.relative_to(ROOT / 'src' / package))]


def test_one_plant_publishes_clock_at_the_graph_rate_several_every_step(tmp_path):
    def plant_params(nodes):
        return [dict(n.parameters) for n in nodes if n.executable == 'plant_sim']

    (one,) = plant_params(sim.sim_nodes(1))
    ctl = servo.shipped_params('sliding_mode_controller')
    control_hz = sim.file_value([ctl], 'sliding_mode_controller', 'control_rate_hz', None)
    assert one['clock_rate_hz'] == control_hz
    # followers step on a timer of /clock: it must tick every plant period
    assert all('clock_rate_hz' not in p for p in plant_params(sim.sim_nodes(2)))
    fast = tmp_path / 'fast.yaml'
    fast.write_text('/**/sliding_mode_controller:\n  ros__parameters:\n'
                    '    control_rate_hz: 50.0\n')
    (one,) = plant_params(sim.sim_nodes(1, [str(fast)]))
    assert one['clock_rate_hz'] == 50.0
    odd = tmp_path / 'odd.yaml'
    odd.write_text('/**/sliding_mode_controller:\n  ros__parameters:\n'
                   '    control_rate_hz: 30.0\n')
    (one,) = plant_params(sim.sim_nodes(1, [str(odd)]))
    assert 'clock_rate_hz' not in one         # 30 Hz does not divide 100 Hz: every step
