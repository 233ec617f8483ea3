"""The run-metrics schema: one name per quantity for every tool that reports run metrics.

The tools are ``sweep`` (the columns of ``runs.parquet``; ``points.parquet`` holds
``<name>_mean`` / ``<name>_sd`` of the float ones and ``fraction_<name>`` of the bool ones),
``run`` (``auv-servo run``'s ``metrics.json``, per vehicle and for the run), ``analyze`` (each
bag section of ``auv-servo analyze``'s ``metrics.json``), and the paper tools ``summarize`` (the
``cases`` of ``auv-servo reproduce``'s ``summary.json``) and ``ensemble`` (the claims' per-seed
metrics), which report the SI quantities here in the paper's units
(:data:`auv_plant_sim.paper.cases.PAPER_UNITS`). Names carry their SI unit as a suffix
(``_m``, ``_s``, ``_m_s``, ``_rad_s``); a quantity only one tool reports is here as well,
marked with that tool.

:func:`schema_metrics` turns the output of :func:`~auv_plant_sim.metrics.run.scenario_metrics`
(or :func:`~auv_plant_sim.metrics.step.step_response_metrics`) and a tool's extras into the
dict that tool reports, so a name is changed here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

__all__ = ['LATE_WINDOW_S', 'TOOLS', 'Quantity', 'QUANTITIES', 'SCHEMA', 'STEP_NAMES',
           'reported', 'schema_metrics']

#: The late window [s]: the end of a run over which ``late_p2p_m``, ``late_propeller_std_rad_s``
#: and ``steady_state_error_m`` are taken (a sweep's is its ``--window``, by default this).
LATE_WINDOW_S = 10.0

#: The tools that report run metrics (see the module docstring).
TOOLS = ('sweep', 'run', 'analyze', 'summarize', 'ensemble')


@dataclass(frozen=True)
class Quantity:
    """One entry of the schema.

    Attributes
    ----------
    name : str
        The key or column, its SI unit as a suffix.
    unit : str
        SI unit (``'1'``: dimensionless; ``''``: a label, a count or a nested record).
    dtype : str
        ``'float'``, ``'int'``, ``'bool'``, ``'str'``, ``'list'`` or ``'dict'``.
    description : str
        One line.
    tools : tuple of str
        The tools that report it (:data:`TOOLS`).
    """

    name: str
    unit: str
    dtype: str
    description: str
    tools: tuple[str, ...]


_ALL_STEP = ('sweep', 'run', 'analyze', 'summarize', 'ensemble')

#: Every quantity, in the order the tools write them.
QUANTITIES: tuple[Quantity, ...] = (
    # which run
    Quantity('run_id', '', 'int', 'run index of a sweep: point_id * seeds + seed index',
             ('sweep',)),
    Quantity('point_id', '', 'int', 'index of the swept point', ('sweep',)),
    Quantity('bag', '', 'str', 'name of the analysed bag', ('analyze',)),
    Quantity('scenario', '', 'str', 'scenario name', ('run',)),
    Quantity('namespace', '', 'str', "the vehicle's ROS namespace", ('run', 'analyze')),
    Quantity('seed', '', 'int', 'noise seed of the run', ('sweep', 'run')),
    Quantity('message_count', '', 'int', 'messages in the bag', ('analyze',)),
    Quantity('setpoint_m', 'm', 'float', 'final setpoint, target frame', ('analyze',)),
    Quantity('setpoint_source', '', 'str', 'where the setpoint came from', ('analyze',)),
    Quantity('target_position_m', 'm', 'float', 'sonar target position in odom',
             ('analyze',)),
    Quantity('target_position_source', '', 'str', 'where the target position came from',
             ('analyze',)),
    Quantity('position_source', '', 'str', "position series used: 'truth' or 'estimate'",
             ('analyze',)),
    Quantity('initial_position_m', 'm', 'float', 'position at the first sample, target frame',
             ('analyze',)),
    Quantity('final_position_m', 'm', 'float', 'position at the last sample, target frame',
             ('analyze',)),
    # step response (metrics.step)
    Quantity('final_error_m', 'm', 'float',
             'position minus the setpoint in force at the end', _ALL_STEP),
    Quantity('steady_state_error_m', 'm', 'float',
             'mean position minus the setpoint over the late window', ('analyze',)),
    Quantity('overshoot_m', 'm', 'float',
             'largest excursion beyond the setpoint of any segment, >= 0', _ALL_STEP),
    Quantity('settling_time_s', 's', 'float',
             "the last segment's settling time from its start; None / NaN if never",
             _ALL_STEP),
    Quantity('settling_band_m', 'm', 'float', "half-width of the last segment's settling band",
             ('run', 'analyze', 'summarize')),
    Quantity('settling_band_rule', '', 'str', 'which rule set the settling band',
             ('run', 'analyze')),
    Quantity('iae_m_s', 'm s', 'float',
             'integral of |position - setpoint in force|, summed over the segments',
             ('sweep', 'run', 'analyze')),
    Quantity('segments', '', 'list', 'step metrics per setpoint segment '
             '(metrics.step.segment_metrics)', ('run', 'analyze')),
    Quantity('late_p2p_m', 'm', 'float', 'peak-to-peak position over the late window',
             _ALL_STEP),
    Quantity('late_propeller_std_rad_s', 'rad/s', 'float',
             'standard deviation of the propeller command over the late window', _ALL_STEP),
    Quantity('propeller_tv_rad_s', 'rad/s', 'float',
             'total variation of the propeller command over the run', ('sweep', 'analyze')),
    Quantity('duration_s', 's', 'float', 'time from the first sample to the last',
             ('run', 'analyze', 'summarize')),
    # estimate, approach, failsafe and command (metrics.step: estimate_errors, min_range,
    # saturation_fraction)
    Quantity('estimate_rmse_m', 'm', 'float', 'RMS of estimate minus true position over the '
             'samples with an estimate', ('sweep', 'run', 'analyze')),
    Quantity('estimate_max_abs_error_m', 'm', 'float', 'largest |estimate - true position| '
             'over the samples with an estimate', ('sweep', 'run', 'analyze')),
    Quantity('min_range_m', 'm', 'float', 'closest true approach to the target: the smallest '
             'true range -x (target frame), negative past the target',
             ('sweep', 'run', 'analyze')),
    Quantity('failsafe_time_s', 's', 'float', 'time the controller spent in failsafe',
             ('sweep', 'analyze')),
    Quantity('saturation_fraction', '1', 'float', 'fraction of the control ticks whose '
             "command is at the controller's limit, |n| >= max_propeller_speed",
             ('sweep', 'run', 'analyze')),
    # sweep and ensemble (sweep.chunk.run_metrics)
    Quantity('amplitude_first_m', 'm', 'float',
             'peak-to-peak position over the first of the verdict windows', ('sweep', 'ensemble')),
    Quantity('amplitude_last_m', 'm', 'float',
             'peak-to-peak position over the last verdict window', ('sweep', 'ensemble')),
    Quantity('decay_ratio', '1', 'float', 'last over first verdict-window amplitude',
             ('sweep', 'ensemble')),
    Quantity('settled', '', 'bool', 'inside the settling band from some time to the end',
             ('sweep',)),
    Quantity('stable', '', 'bool', 'the stability verdict is stable', ('sweep', 'ensemble')),
    Quantity('verdict', '', 'str', 'stability verdict: stable, unstable or undetermined '
             '(its code in run_metrics and the ensemble)', ('sweep', 'ensemble')),
    Quantity('period_s', 's', 'float', 'period of the late oscillation; NaN if none',
             ('sweep',)),
    Quantity('suggest_duration_s', 's', 'float', 'duration that would decide an undetermined '
             'run', ('sweep',)),
    Quantity('suggest_window_s', 's', 'float', 'window that would decide an undetermined run',
             ('sweep',)),
    Quantity('sigma_end_m_s', 'm/s', 'float', 'sliding surface sigma at the end of the run',
             ('ensemble',)),
    # the nodes' own counts
    Quantity('estimator_counts', '', 'dict', "the estimator's per-return status counts",
             ('run',)),
    Quantity('failsafe_cycles', '', 'int', 'control cycles in failsafe', ('run', 'analyze')),
    Quantity('estimator_screened', '', 'dict', 'returns dropped before the filter, by reason',
             ('run',)),
    Quantity('estimator_faults', '', 'dict', 'returns the signal-quality and multipath rules '
             'acted on: low_quality (dropped above max_return_variance), multipath_suspected '
             '(re-acquires refused)', ('run',)),
    Quantity('estimator', '', 'dict', 'estimate against truth: samples compared and velocity '
             'RMSE (the position errors: estimate_rmse_m, estimate_max_abs_error_m)',
             ('analyze',)),
    Quantity('sonar', '', 'dict', "the sonar returns: the estimator's counts and the bag's",
             ('analyze',)),
    Quantity('failsafe_source', '', 'str', 'where failsafe_time_s came from', ('analyze',)),
    Quantity('thruster_tau_estimate_s', 's', 'float', 'final online thruster-lag estimate',
             ('analyze',)),
    Quantity('thruster_tau_log_spread', '1', 'float', "spread of the lag estimate's log",
             ('analyze',)),
    # the run as a whole (auv-servo run)
    Quantity('wall_time_s', 's', 'float', 'wall-clock time of the run', ('run',)),
    Quantity('real_time_factor', '1', 'float', 'simulated over wall-clock time', ('run',)),
    Quantity('mode', '', 'str', "'realtime' or 'sim_time'", ('run',)),
    Quantity('executor', '', 'str', 'the rclpy executor', ('run',)),
    Quantity('stopped_early', '', 'bool', 'stopped before the duration', ('run',)),
    Quantity('stop_reason', '', 'str', 'why it stopped early; None if it did not', ('run',)),
    Quantity('ros_domain_id', '', 'int', 'ROS domain of the graph', ('run',)),
    Quantity('vehicles', '', 'list', 'the per-vehicle metrics, one dict each', ('run',)),
    Quantity('recording', '', 'dict', "the bag recorder's status", ('run',)),
    Quantity('isolation', '', 'str', "'private' or 'visible' ROS domain", ('run',)),
)

#: Name -> :class:`Quantity`.
SCHEMA: dict[str, Quantity] = {q.name: q for q in QUANTITIES}

#: Keys of :func:`~auv_plant_sim.metrics.step.step_response_metrics` -> schema names.
STEP_NAMES: dict[str, str] = {
    'final_error': 'final_error_m', 'overshoot': 'overshoot_m',
    'settling_time_s': 'settling_time_s', 'settling_band': 'settling_band_m',
    'settling_band_rule': 'settling_band_rule', 'iae': 'iae_m_s', 'segments': 'segments',
    'late_p2p': 'late_p2p_m', 'late_command_std': 'late_propeller_std_rad_s',
    'command_total_variation': 'propeller_tv_rad_s', 'duration_s': 'duration_s',
}


def reported(tool: str, dtype: str | None = None) -> tuple[str, ...]:
    """The names ``tool`` reports (of ``dtype`` if given), in schema order."""
    if tool not in TOOLS:
        raise ValueError(f'tool {tool!r} is not one of {", ".join(TOOLS)}')
    return tuple(q.name for q in QUANTITIES
                 if tool in q.tools and (dtype is None or q.dtype == dtype))


def schema_metrics(tool: str, metrics: Mapping[str, Any] | None = None,
                   /, **extras: Any) -> dict[str, Any]:
    """What ``tool`` reports of a run, by schema name and in schema order.

    Parameters
    ----------
    tool : str
        One of :data:`TOOLS`.
    metrics : mapping, optional
        Output of :func:`~auv_plant_sim.metrics.run.scenario_metrics` /
        :func:`~auv_plant_sim.metrics.step.step_response_metrics` (renamed by
        :data:`STEP_NAMES`) or a dict already by schema name; keys ``tool`` does not report
        are left out.
    **extras
        The tool's other values by schema name (they win over ``metrics``); a name that is not
        in the schema, or that the schema does not mark for ``tool``, is a ValueError.

    Returns
    -------
    dict
        The values present, values unchanged (no copy, no conversion).
    """
    names = reported(tool)
    for key in extras:
        if key not in SCHEMA:
            raise ValueError(f'{key!r} is not a name of the run-metrics schema')
        if tool not in SCHEMA[key].tools:
            raise ValueError(f'{key!r} is not marked for {tool!r} in the run-metrics schema')
    values: dict[str, Any] = {}
    for key, value in (metrics or {}).items():
        name = STEP_NAMES.get(key, key)
        if name in SCHEMA:
            values[name] = value
    values.update(extras)
    return {name: values[name] for name in names if name in values}
