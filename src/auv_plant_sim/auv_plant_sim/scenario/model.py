"""The scenario: what one closed-loop run is (plant, sonar, estimator, controller, rates,
events), built from a mapping or a shipped / user YAML file.

Pure (no rclpy); the engines of :mod:`auv_plant_sim.sim` and the node graph of
:mod:`auv_plant_sim.graph.graph` run it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from auv_msgs_util.errors import UserError
from auv_msgs_util.validation import require_divider, require_int, require_range
from auv_plant_sim.scenario.files import available_scenarios
from auv_plant_sim.scenario.files import config_dir
from auv_plant_sim.scenario.files import config_search_path
from auv_plant_sim.plant.dynamics import SurgeParams
from auv_plant_sim.plant.sonar import SonarParams, window_list
from auv_sonar_servo.controller_pipeline import ESTIMATE_TIMEOUT_S
from auv_sonar_servo.estimator_pipeline import ScreeningParams
from auv_sonar_servo.range_estimator import RangeEstimatorParams
from auv_sonar_servo.sliding_mode import SlidingModeParams
from auv_sonar_servo.standoff import check_setpoint


SECTIONS = {'plant': SurgeParams, 'sonar': SonarParams, 'estimator': RangeEstimatorParams,
            'controller': SlidingModeParams}


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything one closed-loop run needs (SI units).

    ``estimator = None`` feeds the controller perfect state measurements (the paper's Fig. 3).
    ``events`` is a list of ``{'t': seconds, '<section>': {field: value}, 'setpoint_m': m}``
    applied once at the first plant tick at or after ``t``. ``setpoint_m`` and every event's
    setpoint must be a stand-off allowed by the controller in force at that time
    (:func:`~auv_sonar_servo.standoff.check_setpoint`); events are checked here, before a run.
    """

    name: str = 'paper_step'
    description: str = ''
    duration_s: float = 60.0
    seed: int = 1
    initial_position_m: float = 0.0
    setpoint_m: float = -2.0
    plant: SurgeParams = field(default_factory=SurgeParams)
    sonar: SonarParams = field(default_factory=SonarParams)
    estimator: RangeEstimatorParams | None = field(default_factory=RangeEstimatorParams)
    controller: SlidingModeParams = field(default_factory=SlidingModeParams)
    plant_rate_hz: float = 100.0
    sonar_rate_hz: float = 20.0
    control_rate_hz: float = 20.0
    truth_rate_hz: float = 20.0
    coast_timeout_s: float = ScreeningParams.coast_timeout_s
    estimate_timeout_s: float = ESTIMATE_TIMEOUT_S
    command_timeout_s: float = 1.0
    events: tuple[dict[str, Any], ...] = ()
    vehicles: int = 1
    vehicle_overrides: tuple[dict[str, Any], ...] = ()

    def __post_init__(self) -> None:
        require_int('vehicles', self.vehicles, ge=1, le=64)
        require_range('duration_s', self.duration_s, gt=0.0, unit='s')
        require_int('seed', self.seed, ge=0)
        require_range('initial_position_m', self.initial_position_m, unit='m')
        check_setpoint(self.setpoint_m, self.controller.min_standoff,
                       self.controller.max_standoff, 'setpoint_m')
        require_range('coast_timeout_s', self.coast_timeout_s, ge=0.0, unit='s')
        require_range('estimate_timeout_s', self.estimate_timeout_s, gt=0.0, unit='s')
        require_range('command_timeout_s', self.command_timeout_s, ge=0.0, unit='s')
        for name in ('plant_rate_hz', 'sonar_rate_hz', 'control_rate_hz', 'truth_rate_hz'):
            require_range(name, getattr(self, name), gt=0.0, le=10000.0, unit='Hz')
            if name != 'plant_rate_hz':
                require_divider(name, getattr(self, name), 'plant_rate_hz', self.plant_rate_hz)
        for i, event in enumerate(self.events):
            if 't' not in event:
                raise UserError(f'events[{i}] = {event!r} is not allowed: needs a time t (s)')
            require_range(f'events[{i}].t', event['t'], ge=0.0, unit='s')
            for key in event:
                if key != 't' and key != 'setpoint_m' and key not in SECTIONS:
                    raise UserError(f'events[{i}].{key} is not allowed: keys are t, '
                                     'setpoint_m, ' + ', '.join(SECTIONS))
        self._check_events()

    def _check_events(self) -> None:
        # Replays the events in the order simulate() applies them, so an event refused by a
        # core (a setpoint outside the stand-off interval, a bad field) fails before the run.
        sections: dict[str, Any] = {'plant': self.plant, 'sonar': self.sonar,
                                    'estimator': self.estimator, 'controller': self.controller}
        setpoint = self.setpoint_m
        order = sorted(range(len(self.events)), key=lambda j: self.events[j]['t'])
        for i in order:
            event = self.events[i]
            for name, params in sections.items():
                if name not in event or params is None:
                    continue
                changes = event[name]
                if not isinstance(changes, Mapping):
                    raise UserError(f'events[{i}].{name} = {changes!r} is not allowed: must be '
                                     'a mapping of field: value')
                known = {f.name for f in dataclasses.fields(params)}
                unknown = sorted(set(changes) - known)
                if unknown:
                    raise UserError(f'events[{i}].{name}.{unknown[0]} is not a known field: '
                                     'allowed are ' + ', '.join(sorted(known)))
                try:
                    sections[name] = params.replace(**changes)
                except ValueError as exc:
                    raise UserError(f'events[{i}].{name}: {exc}') from None
            where = f'events[{i}].setpoint_m' if 'setpoint_m' in event else \
                f'events[{i}]: the setpoint_m in force'
            setpoint = check_setpoint(event.get('setpoint_m', setpoint),
                                      sections['controller'].min_standoff,
                                      sections['controller'].max_standoff, where)

    @property
    def sonar_div(self) -> int:
        """Plant steps per sonar ping."""
        return require_divider('sonar_rate_hz', self.sonar_rate_hz, 'plant_rate_hz',
                               self.plant_rate_hz)

    @property
    def control_div(self) -> int:
        """Plant steps per control cycle."""
        return require_divider('control_rate_hz', self.control_rate_hz, 'plant_rate_hz',
                               self.plant_rate_hz)

    @property
    def screening(self) -> ScreeningParams:
        """The estimator pipeline's screening of a simulated sonar: the defaults, with the
        scenario's ``coast_timeout_s``."""
        return ScreeningParams(coast_timeout_s=self.coast_timeout_s)

    @property
    def setpoint_odom_m(self) -> float:
        """Setpoint as a ground position in ``odom`` [m]."""
        return self.sonar.target_position + self.setpoint_m

    @property
    def position_noise_std(self) -> float:
        """Standard deviation [m] of the position noise the loop closes on: the sonar's with
        an estimator, 0 for perfect state (the settling band's floor, :func:`scenario_metrics`)."""
        return math.sqrt(self.sonar.noise_variance) if self.estimator is not None else 0.0

    @property
    def setpoint_history(self) -> list[tuple[float, float]]:
        """``(t_start_s, setpoint_m)`` of ``setpoint_m`` (from 0 s) and of each event that sets
        one, in the order :func:`simulate` applies them: the setpoint history of the step
        metrics (:func:`~auv_plant_sim.metrics.step.segment_metrics`), target frame [m]."""
        events = sorted(self.events, key=lambda e: e['t'])
        return [(0.0, float(self.setpoint_m))] + [
            (float(e['t']), float(e['setpoint_m'])) for e in events if 'setpoint_m' in e]

    def replace(self, **changes: Any) -> 'Scenario':
        """Return a copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def _section(cls: type, data: Mapping[str, Any] | None, where: str) -> Any:
    data = dict(data or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise UserError(f'{where}.{unknown[0]} is not a known field: allowed are '
                         + ', '.join(sorted(names)))
    for key in ('dropout_windows', 'frozen_windows'):
        if cls is SonarParams and key in data:
            data[key] = window_list(data[key])
    for key in ('initial_variance', 'max_variance'):
        if key in data:
            data[key] = tuple(data[key])
    return cls(**data)


def scenario_from_dict(data: Mapping[str, Any], *, where: str = 'scenario') -> Scenario:
    """Build a :class:`Scenario` from the ``scenario:`` mapping of a YAML file."""
    data = dict(data)
    fields = {f.name for f in dataclasses.fields(Scenario)}
    unknown = sorted(set(data) - fields - {'rates'})
    if unknown:
        raise UserError(f'{where}.{unknown[0]} is not a known field: allowed are '
                         + ', '.join(sorted(fields)))
    rates = data.pop('rates', {}) or {}
    for key, value in rates.items():
        if key not in ('plant_rate_hz', 'sonar_rate_hz', 'control_rate_hz', 'truth_rate_hz'):
            raise UserError(f'{where}.rates.{key} is not a known rate: allowed are '
                             'plant_rate_hz, sonar_rate_hz, control_rate_hz, truth_rate_hz')
        data[key] = value
    for name, cls in SECTIONS.items():
        if name == 'estimator' and data.get(name, {}) in ('perfect', None) and name in data:
            data[name] = None
            continue
        data[name] = _section(cls, data.get(name), f'{where}.{name}')
    data['events'] = tuple(dict(e) for e in data.get('events', ()) or ())
    overrides = data.get('vehicle_overrides', ()) or ()
    if not isinstance(overrides, (list, tuple)) or not all(isinstance(o, Mapping)
                                                          for o in overrides):
        raise UserError(f'{where}.vehicle_overrides is not allowed: must be a list of '
                         'mappings, one per vehicle')
    data['vehicle_overrides'] = tuple(dict(o) for o in overrides)
    return Scenario(**data)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by shipped name (``config/scenarios/NAME.yaml``) or from a YAML file."""
    path = Path(name_or_path)
    if path.suffix not in ('.yaml', '.yml'):
        path = config_dir() / 'scenarios' / f'{name_or_path}.yaml'
        if not path.is_file():
            shipped = available_scenarios()
            if not shipped:
                raise UserError(f'scenario {str(name_or_path)!r}: no shipped scenarios found in '
                                 + ', '.join(map(str, config_search_path())))
            raise UserError(f'scenario {str(name_or_path)!r} is not known: shipped scenarios are '
                             + ', '.join(shipped))
    if not path.is_file():
        raise UserError(f'scenario file {str(path)!r} does not exist')
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise UserError(f'scenario file {str(path)!r} is not valid YAML: '
                         f'{str(exc).splitlines()[0]}') from None
    if not isinstance(doc, dict) or not isinstance(doc.get('scenario'), dict):
        raise UserError(f'scenario file {str(path)!r} must hold a mapping under "scenario:"')
    return scenario_from_dict(doc['scenario'], where=f'{path.name}: scenario')


