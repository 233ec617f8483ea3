"""Several vehicles from one scenario (pure, no rclpy): ``auv-servo run --vehicles N``.

Vehicle ``i`` (0-based) runs the scenario in namespace ``/auv{i+1}`` with noise seed
``seed + i`` (:mod:`auv_msgs_util.namespaces`), then its entry of the scenario's
``vehicle_overrides`` list on top: a mapping of ``seed``, ``initial_position_m``,
``setpoint_m`` and the sections ``plant``, ``sonar``, ``estimator``, ``controller`` (field:
value), e.g.::

    vehicles: 2
    vehicle_overrides:
      - {}
      - {setpoint_m: -3.0, sonar: {noise_amplitude: 0.3}}

The rates, duration and events are shared: every vehicle runs in the one lockstep of the graph.
"""

from __future__ import annotations

from typing import Any, Mapping

from auv_msgs_util.errors import UserError
from auv_msgs_util.namespaces import vehicle_namespace, vehicle_seed
from auv_plant_sim.scenario.model import Scenario

__all__ = ['OVERRIDE_KEYS', 'fleet_size', 'vehicle_scenario', 'vehicle_scenarios',
           'vehicle_namespaces']

OVERRIDE_KEYS = ('seed', 'initial_position_m', 'setpoint_m', 'plant', 'sonar', 'estimator',
                 'controller')
"""What one ``vehicle_overrides`` entry may set."""


def fleet_size(scenario: Scenario, vehicles: int | None = None) -> int:
    """Number of vehicles: ``vehicles`` (``--vehicles``) if given, else the scenario's key.

    Raises ValueError (naming ``--vehicles``) outside [1, 64] or with more
    ``vehicle_overrides`` than vehicles.
    """
    if vehicles is None:
        n = scenario.vehicles
    else:
        if isinstance(vehicles, bool) or not isinstance(vehicles, int) or not 1 <= vehicles <= 64:
            raise UserError(f'--vehicles = {vehicles} is not allowed: must be an integer in '
                             '[1, 64]')
        n = vehicles
    if len(scenario.vehicle_overrides) > n:
        raise UserError(f'vehicle_overrides has {len(scenario.vehicle_overrides)} entries, '
                         f'more than the {n} vehicles: must have at most one per vehicle')
    return n


def vehicle_scenario(scenario: Scenario, index: int) -> Scenario:
    """The scenario vehicle ``index`` (0-based) runs: seed ``seed + index``, then its override.

    Raises ValueError naming ``vehicle_overrides[index].KEY`` for a bad override.
    """
    where = f'vehicle_overrides[{index}]'
    override: Mapping[str, Any] = (scenario.vehicle_overrides[index]
                                   if index < len(scenario.vehicle_overrides) else {})
    unknown = sorted(set(override) - set(OVERRIDE_KEYS))
    if unknown:
        raise UserError(f'{where}.{unknown[0]} is not allowed: keys are '
                         + ', '.join(OVERRIDE_KEYS))
    changes: dict[str, Any] = {'seed': vehicle_seed(scenario.seed, index), 'vehicles': 1,
                               'vehicle_overrides': (),
                               'name': scenario.name}
    for key in ('seed', 'initial_position_m', 'setpoint_m'):
        if key in override:
            changes[key] = override[key]
    for section in ('plant', 'sonar', 'estimator', 'controller'):
        if section not in override:
            continue
        values = override[section]
        params = getattr(scenario, section)
        if not isinstance(values, Mapping) or params is None:
            raise UserError(f'{where}.{section} = {values!r} is not allowed: must be a mapping '
                             'of field: value (and the scenario must have that section)')
        try:
            changes[section] = params.replace(**values)
        except (TypeError, ValueError) as exc:
            raise UserError(f'{where}.{section}: {exc}') from None
    try:
        return scenario.replace(**changes)
    except ValueError as exc:
        raise UserError(f'{where}: {exc}') from None


def vehicle_scenarios(scenario: Scenario, vehicles: int | None = None) -> list[Scenario]:
    """One scenario per vehicle (see :func:`vehicle_scenario`); a single vehicle (N = 1) runs
    ``scenario`` itself."""
    n = fleet_size(scenario, vehicles)
    if n == 1 and not scenario.vehicle_overrides:
        return [scenario]
    return [vehicle_scenario(scenario, i) for i in range(n)]


def vehicle_namespaces(n: int) -> list[str]:
    """Namespaces of an ``n``-vehicle graph: ``['/']`` for one vehicle (today's names), else
    ``/auv1`` ... ``/auvN``."""
    return ['/'] if n == 1 else [vehicle_namespace(i) for i in range(n)]
