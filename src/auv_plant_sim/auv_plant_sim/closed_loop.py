"""Closed-loop scenario simulation from the pure cores: plant, sonar, range estimator and
sliding-mode controller at their own rates, vectorised over a batch of scenarios.

Frames: the plant integrates the ground position ``x`` [m] in ``odom``; the sonar target is at
``sonar.target_position``; the estimator and controller work in the target-fixed frame, where
the vehicle sits at ``x - target_position = -range`` and the setpoint ``setpoint_m`` is a
(negative) stand-off position. The paper's 10 ft step is ``initial 0, target 5.048 m,
setpoint -2.0 m``.

At every plant tick ``t_k = k / plant_rate_hz``: timed events apply; the sonar returns (on its
ticks) feed the estimator; the controller (on its ticks) computes the propeller command from
the newest estimate; the plant advances to ``t_{k+1}`` with the held command.

The nodes' own code decides every step, composed over the batch axis: the sonar stamps and
measures (:class:`~auv_plant_sim.sonar.SonarModel`, stamp disorder included), the return goes
through the estimator pipeline (:mod:`auv_sonar_servo.estimator_pipeline`: screening, validity
against the sonar's ``[min_range, max_range]``, gate, filter, coast) with the range, min_range
and max_range rounded to float32 as sensor_msgs/Range carries them, the controller pipeline
(:mod:`auv_sonar_servo.controller_pipeline`: failsafe, law, integrator hold) commands, and the
plant holds the command (zero after ``command_timeout_s``) over its RK4 sub-steps
(:func:`~auv_plant_sim.dynamics.plant_step`). Times are integer nanoseconds, as in the nodes,
so the graph on sim time and this simulation agree sample for sample. Foreign publishers and
floods (returns from another frame, type or sender) do not exist in a simulated sonar.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Collection, Mapping, Sequence

import numpy as np
import yaml

from auv_msgs_util.errors import UserError
from auv_msgs_util.metrics import Setpoints, step_response_metrics
from auv_msgs_util.validation import require_divider, require_int, require_range
# the shipped YAML files: a light module (``auv-servo --help`` lists the scenarios), re-exported
from auv_plant_sim.config_files import available_scenarios as available_scenarios
from auv_plant_sim.config_files import config_dir as config_dir
from auv_plant_sim.config_files import config_search_path as config_search_path
from auv_plant_sim.dynamics import (NO_COMMAND_NS, SurgeParams, held_command, initial_state,
                                    plant_step)
from auv_plant_sim.sonar import SonarModel, SonarParams, window_list
from auv_sonar_servo.controller_pipeline import (ESTIMATE_TIMEOUT_S, NO_ESTIMATE_NS,
                                                 ControllerPipeline)
from auv_sonar_servo.estimator_pipeline import (EstimatorPipeline, ScreeningParams,
                                                SonarReturn)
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
        sections = {'plant': self.plant, 'sonar': self.sonar, 'estimator': self.estimator,
                    'controller': self.controller}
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
        metrics (:func:`~auv_msgs_util.metrics.segment_metrics`), target frame [m]."""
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


@dataclass
class SimulationResult:
    """Time histories of a closed-loop run, arrays of shape ``(T, *batch_shape)``.

    Positions are in the target frame [m] (``-range``); ``n`` in rad/s; ``thrust`` the lagged
    thrust per unit mass [m/s^2]. Estimator arrays are NaN for perfect-state runs; ``d_hat``
    is the controller's disturbance estimate [m/s^2], NaN while its observer is off;
    ``tau_estimate`` its online thruster-lag estimate [s], NaN while the lag is not estimated
    online (``SlidingModeController.tau_online``).
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    n: np.ndarray
    thrust: np.ndarray
    x_est: np.ndarray
    xdot_est: np.ndarray
    x_est_std: np.ndarray
    sigma: np.ndarray
    lambda1_x_err: np.ndarray
    lambda2_z: np.ndarray
    z: np.ndarray
    switching: np.ndarray
    range_measured: np.ndarray
    nis: np.ndarray
    setpoint: np.ndarray
    counts: dict[str, np.ndarray]
    scenario: Scenario
    d_hat: np.ndarray | None = None
    tau_estimate: np.ndarray | None = None
    every: dict[str, int] = field(default_factory=dict)

    def history(self, name: str) -> np.ndarray:
        """The full plant-rate history ``(T, *batch_shape)`` of ``name``: the array itself, or,
        for a variable recorded only at its own update ticks (``every[name] = d``, see
        :func:`simulate`'s ``record``), each held sample repeated ``d`` times (exact)."""
        values = getattr(self, name)
        d = self.every.get(name, 1)
        return values if d == 1 else np.repeat(values, d, axis=0)[:self.t.size]


def _apply_event(event: Mapping[str, Any], plant: SurgeParams, sonar: SonarModel,
                 estimator: EstimatorPipeline | None,
                 controller: ControllerPipeline) -> SurgeParams:
    if 'plant' in event:
        plant = plant.replace(**event['plant'])
    if 'sonar' in event:
        sonar.params = sonar.params.replace(**event['sonar'])
    if 'estimator' in event and estimator is not None:
        est = estimator.estimator
        est.params = est.params.replace(**event['estimator'])
    if 'controller' in event:
        controller.controller.params = controller.controller.params.replace(
            **event['controller'])
    return plant


def _f32(value: Any) -> np.ndarray:
    # sensor_msgs/Range carries range, min_range and max_range as float32
    return np.asarray(value, dtype=np.float32).astype(float)


#: Variables that change only on a sonar tick / on a control tick (and are held in between).
SONAR_RATE = ('x_est', 'xdot_est', 'x_est_std', 'range_measured', 'nis')
CONTROL_RATE = ('n', 'sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching', 'd_hat',
                'tau_estimate')
#: Calls of ``simulate``'s ``progress`` per run (a sweep's progress bar within a chunk).
PROGRESS_CALLS = 50


#: Engines of :func:`simulate`.
ENGINES = ('auto', 'numpy', 'compiled')
#: Vehicles from which ``engine='auto'`` compiles a batch (a smaller one is not worth the
#: compilation, a few seconds once per process without numba's disk cache).
AUTO_COMPILED_VEHICLES = 64


def simulate(scenario: Scenario, batch_shape: tuple[int, ...] = (), *,
             record: bool | Collection[str] = True,
             seed: int | Sequence[int] | None = None,
             progress: Callable[[float], None] | None = None,
             engine: str = 'auto') -> SimulationResult:
    """Run ``scenario`` for ``duration_s`` on a batch of identical vehicles.

    Parameters
    ----------
    scenario : Scenario
        What to run.
    batch_shape : tuple of int
        Independent copies (different noise draws from one seeded generator).
    record : bool or collection of str
        Keep full time histories; False keeps only the final sample. A collection of names
        keeps only those histories (the others hold the final sample, one row), each at its
        update rate: sonar-rate variables (:data:`SONAR_RATE`) one row per sonar period,
        control-rate ones (:data:`CONTROL_RATE`) one per control period, held in between;
        :meth:`SimulationResult.history` expands them exactly (a sweep's compact memory).
    seed : int or sequence of int, optional
        Overrides ``scenario.seed`` (one per batch row: :class:`~auv_plant_sim.sonar.SonarModel`).
    progress : callable, optional
        Called with the fraction of the steps done (0 to 1, :data:`PROGRESS_CALLS` times per
        run); it does not change the results.
    engine : {'auto', 'numpy', 'compiled'}
        ``numpy`` steps the batch with the cores' array code; ``compiled`` runs each vehicle
        through the cores' scalar rules compiled with numba (:mod:`auv_plant_sim.fused`: the
        same results, several times faster; not for every scenario, see
        :func:`auv_plant_sim.fused.unsupported`); ``auto`` compiles batches of at least
        :data:`AUTO_COMPILED_VEHICLES` vehicles that it can run.
    """
    if engine not in ENGINES:
        raise ValueError(f'engine = {engine!r} is not allowed: one of ' + ', '.join(ENGINES))
    if engine == 'compiled' or (engine == 'auto' and record is not True and int(np.prod(
            batch_shape, dtype=np.int64)) >= AUTO_COMPILED_VEHICLES):
        from auv_plant_sim import fused        # imports numba: only when it may be used
        if engine == 'compiled' or fused.unsupported(scenario, record) is None:
            return fused.simulate(scenario, batch_shape, record=record, seed=seed,
                                  progress=progress)
    sc = scenario
    plant = sc.plant
    dt = 1.0 / sc.plant_rate_hz
    steps = int(round(sc.duration_s * sc.plant_rate_hz))
    sonar_div, control_div = sc.sonar_div, sc.control_div
    sonar_period_ns = int(round(dt * sonar_div * 1e9))
    shape = tuple(batch_shape)
    sonar = SonarModel(sc.sonar, seed=sc.seed if seed is None else seed, batch_shape=shape)
    screening = sc.screening
    estimator = (EstimatorPipeline(sc.estimator, screening, shape)
                 if sc.estimator is not None else None)
    controller = ControllerPipeline(sc.controller, 1.0 / sc.control_rate_hz,
                                    sc.estimate_timeout_s, shape)
    state = initial_state(shape, x0=sc.initial_position_m)
    n_cmd = np.zeros(shape)
    cmd_ns = NO_COMMAND_NS          # when the command was sent (at once to every vehicle)
    pending = sorted(sc.events, key=lambda e: e['t'])

    names = ('x', 'xdot', 'n', 'thrust', 'x_est', 'xdot_est', 'x_est_std', 'sigma',
             'lambda1_x_err', 'lambda2_z', 'z', 'switching', 'range_measured', 'nis',
             'setpoint', 'd_hat', 'tau_estimate')
    full = record is True
    rows = steps + 1 if full else 1
    every = {k: 1 for k in names}
    if not isinstance(record, bool):
        unknown = sorted(set(record) - set(names))
        if unknown:
            raise ValueError(f'record: {unknown[0]!r} is not a history: allowed are '
                             + ', '.join(names))
        every = {k: (sonar_div if k in SONAR_RATE else control_div if k in CONTROL_RATE
                     else 1) if k in record else 0 for k in names}
    hist = {k: np.full((rows if isinstance(record, bool) else
                        steps // every[k] + 1 if every[k] else 1,) + shape, np.nan)
            for k in names}
    last = {k: np.full(shape, np.nan) for k in names}
    no_tau = np.full(shape, np.nan)     # tau_estimate while the lag is not estimated online
    last['n'] = np.zeros(shape)
    for k in ('sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching'):
        last[k] = np.zeros(shape)
    setpoint = sc.setpoint_m
    estimate_ns = np.full(shape, NO_ESTIMATE_NS, dtype=np.int64)   # stamp of the estimate
    # the true state in the target frame, where something reads it (always on the last tick)
    subset = not isinstance(record, bool)
    want_x = record is True or estimator is None or (subset and bool(every['x']))
    want_xdot = record is True or estimator is None or (subset and bool(every['xdot']))
    t = 0.0
    report_every = max(1, steps // PROGRESS_CALLS)
    for k in range(steps + 1):
        t = k * dt
        if progress is not None and k % report_every == 0 and k:
            progress(k / steps)
        t_ns = int(round(k * dt * 1e9))
        while pending and pending[0]['t'] <= t + 1e-12:
            event = pending.pop(0)
            plant = _apply_event(event, plant, sonar, estimator, controller)
            setpoint = float(event.get('setpoint_m', setpoint))
        target = sonar.params.target_position
        x_t = state[..., 0] - target if want_x or k == steps else None
        xdot_t = state[..., 1] + plant.current if want_xdot or k == steps else None
        if k % sonar_div == 0 and k < steps:   # the final sample only records the state
            stamp = sonar.stamp_ns(t_ns, sonar_period_ns)
            r = sonar.measure(state[..., 0], t)
            last['range_measured'] = r
            if estimator is not None:
                p = sonar.params
                res = estimator.step(SonarReturn(stamp, _f32(r), _f32(p.min_range),
                                                 _f32(p.max_range), screening.expected_frame_id,
                                                 screening.expected_radiation_type))
                est = estimator.estimator
                publish = res.publish
                estimate_ns = np.where(publish, stamp, estimate_ns)
                last['nis'] = res.nis
                last['x_est'] = np.where(publish, -est.range, last['x_est'])
                last['xdot_est'] = np.where(publish, -est.range_rate, last['xdot_est'])
                last['x_est_std'] = np.where(publish, est.range_std, last['x_est_std'])
        if k % control_div == 0 and 0 < k < steps:  # like a ROS timer: first tick one period in
            if estimator is None:
                x_in, xdot_in, stamp_in = x_t, xdot_t, np.full(shape, t_ns, dtype=np.int64)
            else:
                x_in, xdot_in, stamp_in = last['x_est'], last['xdot_est'], estimate_ns
            step = controller.step(t_ns, stamp_in, x_in, xdot_in, setpoint)
            n_cmd = step.n
            cmd_ns = t_ns
            last['n'] = n_cmd
            out = step.output
            if out is not None:
                for name in ('sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching'):
                    last[name] = np.where(step.ok, getattr(out, name), last[name])
            last['d_hat'] = controller.controller.d_hat
            ctl = controller.controller
            last['tau_estimate'] = ctl.tau_online[0] if ctl.params.lag_adaptive else no_tau
        if isinstance(record, bool):
            if record or k == steps:   # record=False keeps only the final sample
                last.update(x=x_t, xdot=xdot_t, thrust=state[..., 2],
                            setpoint=np.full(shape, setpoint))
                row = k if record else 0
                for name in names:
                    hist[name][row] = last[name]
        else:                          # some histories, each at its update rate
            last.update(x=x_t, xdot=xdot_t, thrust=state[..., 2])
            if every['setpoint'] or k == steps:
                last['setpoint'] = np.full(shape, setpoint)
            for name in names:
                d = every[name]
                if d and k % d == 0:
                    hist[name][k // d] = last[name]
                elif not d and k == steps:
                    hist[name][0] = last[name]
        if k < steps:
            applied = held_command(n_cmd if shape else float(n_cmd), cmd_ns, t_ns,
                                   sc.command_timeout_s)
            state = plant_step(state, applied, plant, dt)
    t_axis = np.arange(steps + 1) * dt if record is not False else np.array([t])
    counts: dict[str, np.ndarray] = {}
    if estimator is not None:
        counts = {**estimator.estimator.counts,
                  **{k: v for k, v in estimator.counts.items()}}
    return SimulationResult(t=t_axis, counts=counts, scenario=sc,
                            every={k: d for k, d in every.items() if d > 1}, **hist)


def scenario_metrics(sc: Scenario, t: np.ndarray, x: np.ndarray, *,
                     setpoints: Setpoints | None = None, command: np.ndarray | None = None,
                     late_window: float = 10.0, unit_m: float = 1.0) -> dict[str, Any]:
    """Step metrics of a run of ``sc``: the one call of
    :func:`~auv_msgs_util.metrics.step_response_metrics` that ``auv-servo run``, sweeps and the
    paper tools share, per setpoint segment, with the noise-floor settling band.

    Parameters
    ----------
    sc : Scenario
        The scenario run: its initial target-frame position, its position noise (the band's
        floor, :attr:`Scenario.position_noise_std`) and, unless ``setpoints`` is given, its
        setpoint history
        (:attr:`Scenario.setpoint_history`).
    t : numpy.ndarray, shape (T,)
        Sample times [s] from 0.
    x : numpy.ndarray, shape (T,) or (..., T)
        Target-frame position [m] (a batch of runs along the leading axes).
    setpoints : sequence of (float, float), optional
        ``(t_start_s, setpoint_m)`` per change, e.g. what the controller held in a graph run.
    command : numpy.ndarray, optional
        Propeller command, any unit (``late_command_std``, ``command_total_variation``).
    late_window : float
        Late window [s] of ``late_p2p`` and ``late_command_std``.
    unit_m : float
        Metres per output unit of position (the paper tools: ``FT_TO_M``, metrics in ft).
    """
    history = sc.setpoint_history if setpoints is None else setpoints
    scaled = [(t0, sp / unit_m) for t0, sp in history]
    initial = sc.initial_position_m - sc.sonar.target_position
    return step_response_metrics(t, np.asarray(x) / unit_m if unit_m != 1.0 else x,
                                 scaled[-1][1], initial / unit_m, setpoints=scaled,
                                 command=command, late_window=late_window,
                                 noise_std=sc.position_noise_std / unit_m)
