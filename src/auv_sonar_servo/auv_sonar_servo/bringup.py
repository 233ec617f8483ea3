"""The bringup description of the onboard servo: which node executables run, under which names,
in which namespace, with which parameter files (pure, no rclpy, no ``launch``).

One description serves every way of starting the graph: ``ros2 launch auv_sonar_servo
servo.launch.py`` turns each :class:`NodeSpec` into a ``launch_ros.actions.Node``
(:meth:`NodeSpec.launch_kwargs`), ``auv-servo up`` starts each as a process
(:meth:`NodeSpec.command`), and the launch files are generated from it
(:func:`launch_file_text`, ``tools/launch_files.py``), so they hold no logic of their own.
The simulation (``auv_plant_sim.graph.bringup``) extends it with the plant and the recorder.

Parameters of a node, in the order they apply (a later one wins, as rcl applies them): the
node's shipped file (``config/<node>.yaml``), the user's files in the order given, then the few
values the description itself decides (``use_sim_time``; the plant's clock and seed).
"""

from __future__ import annotations

import os
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from auv_msgs_util.errors import UserError
from auv_msgs_util.namespaces import namespace_prefix, normalize_namespace

__all__ = ['PACKAGE', 'ESTIMATOR', 'CONTROLLER', 'LaunchArgument', 'NodeSpec', 'SERVO_ARGUMENTS',
           'config_dir', 'shipped_params', 'servo_nodes', 'servo_launch', 'parse_bool',
           'parse_files', 'ros_value', 'launch_file_text', 'SERVO_LAUNCH_FILE']

PACKAGE = 'auv_sonar_servo'
#: The onboard nodes: (executable, node name) of the range estimator and the controller.
ESTIMATOR = 'range_estimator'
CONTROLLER = 'sliding_mode_controller'


@dataclass(frozen=True)
class LaunchArgument:
    """One launch argument (``name:=value``): its default text and a one-line description."""

    name: str
    default: str
    description: str


@dataclass(frozen=True)
class NodeSpec:
    """One node process of a graph.

    Attributes
    ----------
    package, executable : str
        The ROS package and its console script (``ros2 run PACKAGE EXECUTABLE``).
    name : str
        Node name (``-r __node:=NAME``).
    namespace : str
        Namespace (``-r __ns:=NS``), ``'/'`` for none.
    params_files : tuple of str
        Parameter files, applied in order.
    parameters : tuple of (str, value)
        Parameters applied after the files (``-p NAME:=VALUE``), in order.
    arguments : tuple of str
        The executable's own arguments, before ``--ros-args``.
    """

    package: str
    executable: str
    name: str
    namespace: str = '/'
    params_files: tuple[str, ...] = ()
    parameters: tuple[tuple[str, Any], ...] = ()
    arguments: tuple[str, ...] = field(default=())

    @property
    def label(self) -> str:
        """The node's name with its namespace, no leading slash: ``auv1/range_estimator``
        (how ``auv-servo up`` prefixes its log lines and names it in errors)."""
        return namespace_prefix(self.namespace) + self.name

    def ros_arguments(self) -> list[str]:
        """The ``--ros-args`` block: node name, namespace, parameter files, parameters."""
        out = ['--ros-args', '-r', f'__node:={self.name}']
        if normalize_namespace(self.namespace) != '/':
            out += ['-r', f'__ns:={normalize_namespace(self.namespace)}']
        for path in self.params_files:
            out += ['--params-file', path]
        for name, value in self.parameters:
            out += ['-p', f'{name}:={ros_value(value)}']
        return out

    def command(self, executable_path: str | os.PathLike[str]) -> list[str]:
        """The command line that starts this node from ``executable_path``."""
        return [os.fspath(executable_path), *self.arguments, *self.ros_arguments()]

    def launch_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``launch_ros.actions.Node`` for this node (parameters as the
        files, then one dictionary, so they apply in the order of :meth:`ros_arguments`)."""
        parameters: list[Any] = list(self.params_files)
        if self.parameters:
            parameters.append(dict(self.parameters))
        kwargs: dict[str, Any] = dict(package=self.package, executable=self.executable,
                                      name=self.name, output='screen', parameters=parameters)
        if normalize_namespace(self.namespace) != '/':
            kwargs['namespace'] = normalize_namespace(self.namespace)
        if self.arguments:
            kwargs['arguments'] = list(self.arguments)
        return kwargs


def ros_value(value: Any) -> str:
    """``value`` as the YAML text of a ``-p NAME:=VALUE`` override (``true``, ``2.5``, ``'x'``)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(ros_value(v) for v in value) + ']'
    return "'" + str(value).replace("'", "''") + "'"


def config_dir(package: str = PACKAGE, module_file: str | Path | None = None,
               prefixes: str | None = None) -> Path:
    """The folder of ``package``'s shipped parameter files: ``<prefix>/share/<package>/config``
    of the install this module belongs to, else the source tree's ``config`` (an editable
    install), else the first ``share/<package>/config`` on ``AMENT_PREFIX_PATH``."""
    here = Path(module_file or __file__).resolve()
    pkg = next((p for p in here.parents if p.name == package), here.parent)
    share = Path('share') / package / 'config'
    candidates = []
    if pkg.parent.name in ('site-packages', 'dist-packages') and len(pkg.parents) > 3:
        candidates.append(pkg.parents[3] / share)
    candidates.append(pkg.parent / 'config')
    env = os.environ.get('AMENT_PREFIX_PATH', '') if prefixes is None else prefixes
    candidates += [Path(p) / share for p in env.split(os.pathsep) if p]
    return next((c.resolve() for c in candidates if c.is_dir()), candidates[0])


def shipped_params(node: str, package: str = PACKAGE) -> str:
    """The shipped parameter file of ``node`` (``config/<node>.yaml``)."""
    return str(config_dir(package) / f'{node}.yaml')


def servo_nodes(namespace: str = '/', params_files: Sequence[str] = (),
                use_sim_time: bool = False) -> list[NodeSpec]:
    """The range estimator and the controller of one vehicle in ``namespace``.

    Parameters
    ----------
    namespace : str
        The vehicle's namespace (``'/'``: none).
    params_files : sequence of str
        The user's parameter files, applied after each node's shipped file (a file may hold
        both nodes' sections, ``/**/range_estimator:`` and ``/**/sliding_mode_controller:``).
    use_sim_time : bool
        Run on ``/clock`` (a simulator or a bag) instead of the system clock.
    """
    ns = normalize_namespace(namespace)
    return [NodeSpec(PACKAGE, node, node, ns, (shipped_params(node), *params_files),
                     (('use_sim_time', bool(use_sim_time)),))
            for node in (ESTIMATOR, CONTROLLER)]


SERVO_ARGUMENTS = (
    LaunchArgument('namespace', '', "the vehicle's namespace, e.g. /auv1 (default: none)"),
    LaunchArgument('params_file', '', 'a parameter file applied after the shipped ones '
                   '(sections /**/range_estimator and /**/sliding_mode_controller); several '
                   'separated by commas'),
    LaunchArgument('use_sim_time', 'false', 'run on /clock (a simulator or a bag) instead of '
                   'the system clock: true or false'),
)
"""The arguments of ``servo.launch.py``."""


def parse_bool(text: str, name: str) -> bool:
    """A launch argument's ``true`` / ``false`` (any case, or 1 / 0); UserError naming it."""
    value = str(text).strip().lower()
    if value in ('true', '1'):
        return True
    if value in ('false', '0'):
        return False
    raise UserError(f'{name} = {text!r} is not allowed: must be true or false')


def parse_files(text: str, name: str = 'params_file') -> tuple[str, ...]:
    """A comma-separated list of existing files (empty: none); UserError naming the first
    missing one."""
    files = tuple(p.strip() for p in str(text).split(',') if p.strip())
    for path in files:
        if not Path(path).is_file():
            raise UserError(f'{name} = {path!r} is not allowed: no such file')
    return tuple(str(Path(p).resolve()) for p in files)


def servo_launch(values: Mapping[str, str]) -> list[NodeSpec]:
    """:func:`servo_nodes` from the text values of :data:`SERVO_ARGUMENTS` (what
    ``servo.launch.py`` passes)."""
    return servo_nodes(values.get('namespace', ''), parse_files(values.get('params_file', '')),
                       parse_bool(values.get('use_sim_time', 'false'), 'use_sim_time'))


_LAUNCH_TEMPLATE = '''\
"""``ros2 launch {package} {file_name}``

{summary}

Arguments (``name:=value``):

{argument_lines}

Generated by tools/launch_files.py from {module} (the bringup description that
auv-servo up starts too): change that, not this file.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from {module} import {arguments} as ARGUMENTS, {function} as nodes_of


def _nodes(context):
    values = {{a.name: LaunchConfiguration(a.name).perform(context) for a in ARGUMENTS}}
    return [Node(**spec.launch_kwargs()) for spec in nodes_of(values)]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(a.name, default_value=a.default, description=a.description)
         for a in ARGUMENTS] + [OpaqueFunction(function=_nodes)])
'''


def launch_file_text(package: str, file_name: str, module: str, arguments_name: str,
                     function_name: str, arguments: Sequence[LaunchArgument],
                     summary: str) -> str:
    """The text of a launch file that declares ``arguments`` (the module's
    ``arguments_name``) and starts the nodes ``module.function_name(values)`` describes."""
    lines = [textwrap.fill(f'{a.name} (default {a.default!r}): {a.description}', 96,
                           initial_indent='- ', subsequent_indent='  ') for a in arguments]
    return _LAUNCH_TEMPLATE.format(package=package, file_name=file_name,
                                   summary=textwrap.fill(summary, 96),
                                   argument_lines='\n'.join(lines),
                                   module=module, arguments=arguments_name,
                                   function=function_name)


#: The launch file of this package: (path in the package, text).
SERVO_LAUNCH_FILE = ('launch/servo.launch.py', launch_file_text(
    PACKAGE, 'servo.launch.py', 'auv_sonar_servo.bringup', 'SERVO_ARGUMENTS', 'servo_launch',
    SERVO_ARGUMENTS, 'The onboard servo of one vehicle: the range estimator and the '
    'sliding-mode controller.'))
