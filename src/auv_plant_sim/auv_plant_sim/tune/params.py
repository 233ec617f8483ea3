"""ROS 2 parameter files of the servo nodes from a scenario, and back (pure: no rclpy).

:func:`write_params_files` writes ``sliding_mode_controller.yaml`` and
``range_estimator.yaml`` in the format ``--ros-args --params-file``, ``ros2 param load`` and
``auv-servo run --params-file`` read (``/**/NODE: ros__parameters: {...}``, any namespace):
the controller's law parameters and the estimator's filter parameters, named as the nodes
declare them. :func:`params_file_overrides` turns such files into the ``SECTION.FIELD``
overrides of a scenario (:mod:`auv_plant_sim.scenario.overrides`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Iterable

import yaml

from auv_msgs_util.errors import UserError
from auv_msgs_util.namespaces import node_section
from auv_plant_sim.scenario.model import Scenario
from auv_sonar_servo.estimator_pipeline import FILTER_FIELDS
from auv_sonar_servo.sliding_mode import SlidingModeParams

__all__ = ['CONTROLLER_NODE', 'ESTIMATOR_NODE', 'NODE_FIELDS', 'IGNORED_PARAMETERS',
           'node_parameters', 'params_file_overrides', 'write_params_files']

CONTROLLER_NODE = 'sliding_mode_controller'
ESTIMATOR_NODE = 'range_estimator'
#: Per node: parameter name -> the scenario field it sets (the law's parameters are the
#: :class:`SlidingModeParams` fields, the controller node's ``LAW_FIELDS``).
NODE_FIELDS: dict[str, dict[str, str]] = {
    CONTROLLER_NODE: {**{f.name: f'controller.{f.name}'
                         for f in dataclasses.fields(SlidingModeParams)},
                      'setpoint': 'scenario.setpoint_m',
                      'estimate_timeout_s': 'scenario.estimate_timeout_s'},
    ESTIMATOR_NODE: {**{name: f'estimator.{name}' for name in FILTER_FIELDS},
                     'coast_timeout_s': 'scenario.coast_timeout_s'},
}
#: Parameters a file may hold that ``auv-servo run`` sets itself (ignored there).
IGNORED_PARAMETERS = ('use_sim_time',)
#: Stand-in of an infinite value in a parameter file (as the node graph passes it).
INF_STANDIN = 1e6


def _plain(value: Any) -> Any:
    # a parameter value: Python scalar, +-inf as +-INF_STANDIN
    if hasattr(value, 'item'):
        value = value.item()
    if isinstance(value, float) and math.isinf(value):
        return INF_STANDIN if value > 0 else -INF_STANDIN
    return value


def node_parameters(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """Per node, the parameters that make it run ``scenario``'s controller and estimator:
    the law's fields of ``scenario.controller`` and the filter's of ``scenario.estimator``."""
    ctl = {f.name: _plain(getattr(scenario.controller, f.name))
           for f in dataclasses.fields(SlidingModeParams)}
    out = {CONTROLLER_NODE: ctl}
    if scenario.estimator is not None:
        out[ESTIMATOR_NODE] = {name: _plain(getattr(scenario.estimator, name))
                               for name in FILTER_FIELDS}
    return out


def write_params_files(scenario: Scenario, folder: Path, header: str = '') -> list[Path]:
    """Write ``folder/NODE.yaml`` for each node of :func:`node_parameters` (atomically); the
    paths written. ``header`` (lines) becomes a comment at the top."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for node, params in node_parameters(scenario).items():
        path = folder / f'{node}.yaml'
        text = ''.join(f'# {line}\n' for line in header.splitlines())
        text += (f'# ros2 run auv_sonar_servo {node} --ros-args --params-file {node}.yaml\n'
                 + yaml.safe_dump({f'/**/{node}': {'ros__parameters': params}},
                                  sort_keys=False))
        tmp = path.with_name(f'.{path.name}.tmp')
        tmp.write_text(text)
        os.replace(tmp, path)
        paths.append(path)
    return paths


def params_file_overrides(paths: Iterable[Path | str],
                          where: str = '--params-file') -> dict[str, Any]:
    """The scenario overrides (``{'SECTION.FIELD': value}``) of ROS 2 parameter files, in
    order (a later file wins): each file's ``sliding_mode_controller`` and
    ``range_estimator`` sections (``/**/NODE``, ``NODE``, ``/NODE`` or ``/NS/NODE``, as
    :func:`~auv_msgs_util.namespaces.node_section` finds them); other nodes' sections are
    ignored, and so is ``use_sim_time``. A file without either section, or a parameter the
    run cannot set, is a one-line :class:`UserError` naming it."""
    out: dict[str, Any] = {}
    for path in paths:
        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise UserError(f'{where} {path}: not valid YAML '
                            f'({str(exc).splitlines()[0]})') from None
        found = False
        for node, fields in NODE_FIELDS.items():
            section = node_section(doc, node)
            if section is None:
                continue
            found = True
            for name, value in section.items():
                if name in IGNORED_PARAMETERS:
                    continue
                if name not in fields:
                    raise UserError(f'{where} {path}: {node} parameter {name!r} is not one '
                                    'auv-servo run can set: allowed are '
                                    + ', '.join(sorted(fields)))
                out[fields[name]] = value
        if not found:
            raise UserError(f'{where} {path}: no ros__parameters of {CONTROLLER_NODE} or '
                            f'{ESTIMATOR_NODE} (keys /**/NODE, NODE, /NODE or /NS/NODE)')
    return out
