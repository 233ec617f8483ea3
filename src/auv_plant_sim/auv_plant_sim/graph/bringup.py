"""The bringup description of the simulated graph: the onboard servo
(:mod:`auv_sonar_servo.bringup`) plus a plant per vehicle and, optionally, the recorder (pure:
no rclpy, no ``launch``).

``ros2 launch auv_plant_sim sim.launch.py`` and ``auv-servo up`` both start what
:func:`sim_nodes` describes. Vehicle 1's plant owns simulated time (``publish_clock``) and
every other node follows its ``/clock`` (``use_sim_time``); with ``vehicles`` N > 1 vehicle
``i`` runs in ``/auv<i>`` with the noise seed ``seed + i - 1`` (``seed`` as the parameter files
give it), as ``auv-servo run --vehicles N`` does. One vehicle's plant publishes ``/clock`` at
the graph's fastest rate (:func:`clock_rate`, 20 Hz with the shipped files) rather than every
plant step: each node on sim time wakes for every ``/clock``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from auv_msgs_util.errors import UserError
from auv_msgs_util.namespaces import (node_section, normalize_namespace, topic_in,
                                      vehicle_namespace, vehicle_seed)
from auv_sonar_servo.bringup import (CONTROLLER, LaunchArgument, NodeSpec, SERVO_ARGUMENTS,
                                     config_dir, launch_file_text, parse_bool, parse_files,
                                     servo_nodes, shipped_params)
from auv_sonar_servo.topics import GLOBAL_TOPICS, VEHICLE_TOPICS

__all__ = ['PACKAGE', 'PLANT', 'RECORDER', 'SIM_ARGUMENTS', 'SIM_LAUNCH_FILE', 'graph_topics',
           'clock_rate', 'file_value', 'recorder_node', 'sim_nodes', 'sim_launch',
           'vehicle_namespaces']

PACKAGE = 'auv_plant_sim'
PLANT = 'plant_sim'
#: The recorder: (package, executable, node name).
RECORDER = ('auv_msgs_util', 'record', 'recorder')
MAX_VEHICLES = 64


def vehicle_namespaces(vehicles: int, namespace: str = '/') -> list[str]:
    """``[namespace]`` for one vehicle, else ``/auv1`` ... ``/auvN``."""
    if vehicles == 1:
        return [normalize_namespace(namespace)]
    return [vehicle_namespace(i) for i in range(vehicles)]


def graph_topics(namespaces: Sequence[str]) -> list[str]:
    """The topics the recorder records: each vehicle's topics, then ``/clock`` and
    ``/diagnostics``."""
    return [topic_in(ns, t) for ns in namespaces for t in VEHICLE_TOPICS] + list(GLOBAL_TOPICS)


def recorder_node(namespaces: Sequence[str], record_dir: str | None = None, *,
                  overwrite: bool = False, use_sim_time: bool = True) -> NodeSpec:
    """The recorder of the vehicles in ``namespaces``: every :func:`graph_topics` topic into
    ``record_dir`` (None: the recorder's default ``rosbag2_<date>`` folder), logged on
    ``/clock`` with ``use_sim_time``."""
    args: list[str] = ['-o', record_dir] if record_dir else []
    args += ['--overwrite'] if overwrite else []
    return NodeSpec(RECORDER[0], RECORDER[1], RECORDER[2],
                    arguments=(*args, *graph_topics(namespaces)),
                    parameters=(('use_sim_time', bool(use_sim_time)),))


def file_value(files: Sequence[str], node: str, name: str, default: Any) -> Any:
    """Parameter ``name`` of ``node`` as the last of the parameter ``files`` that sets it
    gives it (``default`` when none does)."""
    value = default
    for path in files:
        section = node_section(yaml.safe_load(Path(path).read_text()), node)
        params = (section or {}).get('ros__parameters', section or {})
        if isinstance(params, dict) and name in params:
            value = params[name]
    return value


def clock_rate(plant_files: Sequence[str], controller_files: Sequence[str]) -> float | None:
    """The ``/clock`` rate the plant owning time needs [Hz]: the fastest of the control, sonar
    and truth rates (every timer and message of the graph falls on its ticks); None (every
    plant step) when that does not divide the plant rate."""
    plant = float(file_value(plant_files, PLANT, 'plant_rate_hz', 100.0))
    rate = max(float(file_value(controller_files, CONTROLLER, 'control_rate_hz', 20.0)),
               float(file_value(plant_files, PLANT, 'sonar_rate_hz', 20.0)),
               float(file_value(plant_files, PLANT, 'truth_rate_hz', 100.0)))
    ratio = plant / rate
    return rate if rate > 0 and abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1 else None


def sim_nodes(vehicles: int = 1, params_files: Sequence[str] = (), *, namespace: str = '/',
              sim_speed: float = 1.0, record: bool = False, record_dir: str | None = None,
              overwrite: bool = False) -> list[NodeSpec]:
    """Every node of the simulated graph, in start order: the recorder first (so it sees the
    first messages), then each vehicle's estimator, controller and plant.

    Parameters
    ----------
    vehicles : int
        Number of vehicles, 1 .. 64.
    params_files : sequence of str
        The user's parameter files, applied to every node after its shipped file.
    namespace : str
        With one vehicle, its namespace (``'/'``: none).
    sim_speed : float
        Simulated seconds per wall second of vehicle 1's plant (0: as fast as it can).
    record, record_dir, overwrite
        Start the recorder on every graph topic, into ``record_dir`` (None: the recorder's
        default ``rosbag2_<date>`` folder), replacing a bag there with ``overwrite``.
    """
    if not 1 <= vehicles <= MAX_VEHICLES:
        raise UserError(f'vehicles = {vehicles} is not allowed: must be 1 .. {MAX_VEHICLES}')
    if not sim_speed >= 0.0:
        raise UserError(f'sim_speed = {sim_speed} is not allowed: must be >= 0 (0 = as fast '
                        'as possible)')
    if vehicles > 1 and normalize_namespace(namespace) != '/':
        raise UserError(f'namespace = {namespace!r} is not allowed with vehicles = {vehicles}: '
                        'the vehicles run in /auv1 ... /auvN')
    plant_files = (str(config_dir(PACKAGE) / f'{PLANT}.yaml'), *params_files)
    seed = int(file_value(plant_files, PLANT, 'seed', 1))
    # one vehicle: /clock at the graph's fastest rate, not every plant step, so each node on
    # sim time wakes for it 5x less often (benchmarks/bench_node_cpu.py); several: every step,
    # since the other plants step on a timer of that /clock
    rate = clock_rate(plant_files, (shipped_params(CONTROLLER), *params_files)) \
        if vehicles == 1 else None
    namespaces = vehicle_namespaces(vehicles, namespace)
    nodes: list[NodeSpec] = []
    if record:
        nodes.append(recorder_node(namespaces, record_dir, overwrite=overwrite))
    for i, ns in enumerate(namespaces):
        nodes += servo_nodes(ns, params_files, use_sim_time=True)
        own: list[tuple[str, Any]] = [('publish_clock', i == 0)]
        own += [('sim_speed', float(sim_speed))] if i == 0 else [('use_sim_time', True)]
        if i == 0 and rate is not None:
            own.append(('clock_rate_hz', rate))
        if vehicles > 1:
            own.append(('seed', vehicle_seed(seed, i)))
        nodes.append(NodeSpec(PACKAGE, PLANT, PLANT, ns, plant_files, tuple(own)))
    return nodes


def _int(text: str, name: str) -> int:
    try:
        return int(str(text).strip())
    except ValueError:
        raise UserError(f'{name} = {text!r} is not allowed: must be an integer') from None


def _float(text: str, name: str) -> float:
    try:
        return float(str(text).strip())
    except ValueError:
        raise UserError(f'{name} = {text!r} is not allowed: must be a number') from None


SIM_ARGUMENTS = (
    LaunchArgument('vehicles', '1', 'number of vehicles; N > 1 runs them in /auv1 ... /auvN '
                   'on one /clock, vehicle i with seed + i - 1'),
    LaunchArgument('namespace', '', "with one vehicle, its namespace (default: none)"),
    *(a for a in SERVO_ARGUMENTS if a.name == 'params_file'),
    LaunchArgument('sim_speed', '1.0', 'simulated seconds per wall second (0 = as fast as '
                   'possible)'),
    LaunchArgument('record', 'false', 'also start the recorder on every graph topic: true or '
                   'false'),
    LaunchArgument('bag', '', "the recorder's bag folder (default: rosbag2_<date> in the "
                   'working directory)'),
)
"""The arguments of ``sim.launch.py``."""


def sim_launch(values: Mapping[str, str]) -> list[NodeSpec]:
    """:func:`sim_nodes` from the text values of :data:`SIM_ARGUMENTS` (what ``sim.launch.py``
    passes)."""
    return sim_nodes(_int(values.get('vehicles', '1'), 'vehicles'),
                     parse_files(values.get('params_file', '')),
                     namespace=values.get('namespace', '') or '/',
                     sim_speed=_float(values.get('sim_speed', '1.0'), 'sim_speed'),
                     record=parse_bool(values.get('record', 'false'), 'record'),
                     record_dir=values.get('bag') or None)


#: The launch file of this package: (path in the package, text).
SIM_LAUNCH_FILE = ('launch/sim.launch.py', launch_file_text(
    PACKAGE, 'sim.launch.py', 'auv_plant_sim.graph.bringup', 'SIM_ARGUMENTS', 'sim_launch',
    SIM_ARGUMENTS, 'The simulated graph: per vehicle the plant, the range estimator and the '
    'sliding-mode controller, vehicle 1 publishing /clock; optionally the recorder.'))
