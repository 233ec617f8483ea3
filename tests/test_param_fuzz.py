"""Property-based fuzzing of every declared parameter of every node through the real
parameter services (issue 5).

One Graph (the three nodes on sim time, noise-free paper step) serves the whole module; a tester
node in the graph's executor talks to the ``/<node>/set_parameters`` services with
``AsyncParameterClient``, exactly as ``ros2 param set`` does. Hypothesis draws (node, parameter,
value) triples from every PARAMS table with values that are NaN, +-inf, negative, zero, huge,
tiny, or of the wrong type (strings for doubles, doubles for strings and integers, bools,
integer, string and empty arrays). For each set:

* it is either refused with a non-empty reason, leaving the ROS value and the core unchanged,
  or accepted only when valid: right type, within the declared range and choices, finite
  (``inf`` only where the core documents it), and the core then holds exactly that value and
  its dataclass re-validates;
* read-only parameters are always refused;
* no callback raises (the executor would re-raise it: a node crash);
* stepping the graph afterwards leaves every numeric state finite (plant.state,
  estimator x and P, controller z).

Each example starts from the defaults and a snapshot of the numeric state, so a failure
replays and shrinks to the one offending set. The last test restores the defaults through the
services and checks that the loop, starting from wherever the fuzzing left the vehicle, still
reaches the setpoint.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
import rclpy
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from auv_plant_sim.plant import node as plant_sim_node
from auv_plant_sim.plant.node import PLANT_FIELDS, SONAR_FIELDS, WINDOW_FIELDS
from auv_sonar_servo import range_estimator_node, sliding_mode_controller_node
from auv_sonar_servo.range_estimator_node import FILTER_FIELDS
from auv_plant_sim.graph.graph import Graph
from auv_sonar_servo.sliding_mode_controller_node import LAW_FIELDS
from scenario_helpers import quiet_scenario

pytestmark = pytest.mark.graph

T = Parameter.Type
TABLES = {'plant_sim': plant_sim_node.PARAMS,
          'range_estimator': range_estimator_node.PARAMS,
          'sliding_mode_controller': sliding_mode_controller_node.PARAMS}
ALL_PARAMS = [(node, spec) for node, table in TABLES.items() for spec in table]
# Where an infinite value is meaningful by the core's own documentation.
INF_OK = {('range_estimator', 'gate_threshold'),      # "inf opens the gate"
          ('range_estimator', 'max_range_variance'),  # RangeEstimatorParams: inf = no cap
          ('plant_sim', 'max_propeller_speed')}        # SurgeParams: inf = no limit
STEPS_PER_EXAMPLE = 300          # 3 s of simulated time after each example's sets

DOUBLES = [math.nan, math.inf, -math.inf, -1.0, -1e300, 0.0, -0.0, 1e300, 1e-300, 5e-324,
           -1e-300, 1e6, 0.5, 3.0, 7200.0]
INTS = [0, -1, 1, 2, 7, 10**6, 2**31, 2**63 - 1, -2**63]
STRINGS = ['', 'abc', '1.0', 'nan', 'inf', 'sat', 'tanh', 'uniform', 'gaussian', 'none',
           'timer', 'estimate', 'sonar', ' ']
DOUBLE_ARRAYS = [[], [math.nan, 1.0], [1.0, math.inf], [1.0, 2.0], [1.0], [-5.0, -1.0],
                 [2.0, 1.0], [1e300, 1e300], [0.0, 0.0], [1.0, 2.0, 3.0, 4.0], [0.5, 1.5, 1.0, 3.0]]

wrong_or_any = st.one_of(
    st.sampled_from(INTS).map(lambda v: (T.INTEGER, v)),
    st.integers(-2**63, 2**63 - 1).map(lambda v: (T.INTEGER, v)),
    st.booleans().map(lambda v: (T.BOOL, v)),
    st.sampled_from(STRINGS).map(lambda v: (T.STRING, v)),
    st.sampled_from(DOUBLE_ARRAYS).map(lambda v: (T.DOUBLE_ARRAY, v)),
    st.sampled_from([[], [1, 2], [3], [0, 0], [-1, 5]]).map(lambda v: (T.INTEGER_ARRAY, v)),
    st.sampled_from([[], ['a'], ['1.0', '2.0']]).map(lambda v: (T.STRING_ARRAY, v)),
    st.sampled_from([[], [True], [False, True]]).map(lambda v: (T.BOOL_ARRAY, v)),
    st.sampled_from(DOUBLES).map(lambda v: (T.DOUBLE, v)),
)
hostile_doubles = st.one_of(
    st.sampled_from(DOUBLES),
    st.floats(allow_nan=True, allow_infinity=True),
    st.tuples(st.sampled_from([-1.0, 1.0]), st.integers(-320, 308)).map(
        lambda se: se[0] * 10.0 ** se[1]),             # log-uniform magnitudes
).map(lambda v: (T.DOUBLE, v))
hostile_arrays = st.one_of(
    st.sampled_from(DOUBLE_ARRAYS),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6),
).map(lambda v: (T.DOUBLE_ARRAY, v))


def value_for(spec) -> st.SearchStrategy:
    """Mostly values of the parameter's own type at the hostile edges, else anything."""
    own = {float: hostile_doubles, list: hostile_arrays,
           int: st.sampled_from(INTS).map(lambda v: (T.INTEGER, v)),
           str: st.sampled_from(STRINGS).map(lambda v: (T.STRING, v)),
           bool: st.booleans().map(lambda v: (T.BOOL, v))}[spec.type]
    return st.one_of(own, own, wrong_or_any)


sets = st.lists(st.sampled_from(ALL_PARAMS).flatmap(
    lambda ps: st.tuples(st.just(ps), value_for(ps[1]))), min_size=1, max_size=4)


def spec_of(node: str, name: str):
    return next(s for s in TABLES[node] if s.name == name)


def one(node: str, name: str, ptype, value):
    return [((node, spec_of(node, name)), (ptype, value))]


class Env:
    """The graph, the tester's parameter clients and the state to restore before each example."""

    def __init__(self, context: Context) -> None:
        self.scenario = quiet_scenario()
        self.graph = Graph(self.scenario, context=context)
        self.tester = rclpy.create_node('param_fuzz_tester', context=context)
        self.graph.executor.add_node(self.tester)
        self.clients = {name: AsyncParameterClient(self.tester, name) for name in TABLES}
        for name, client in self.clients.items():
            self.graph.spin_until(lambda c=client: c.wait_for_services(timeout_sec=0.0),
                                  f'the parameter services of {name}', timeout_s=10.0)
        self.defaults = {name: {s.name: self.graph.nodes[name].get_parameter(s.name).value
                                for s in table if not s.read_only}
                         for name, table in TABLES.items()}
        self.graph.plant.publish_clock_now()
        self.run(300)            # a settled-ish, moving vehicle with an initialised filter
        self.snapshot = self._numeric_state()

    def _numeric_state(self):
        g = self.graph
        return (g.plant.state.copy(), copy.deepcopy(g.estimator.estimator),
                copy.deepcopy(g.controller.controller))

    def restore(self) -> None:
        """Defaults (directly, atomically) and the snapshot of the numeric state."""
        g = self.graph
        for name, vals in self.defaults.items():
            result = g.nodes[name].set_parameters_atomically(
                [Parameter(k, value=v) for k, v in vals.items()])
            assert result.successful, f'restoring {name} defaults: {result.reason}'
        state, est, ctl = self.snapshot
        g.plant.state = state.copy()
        g.estimator.estimator = copy.deepcopy(est)
        g.controller.controller = copy.deepcopy(ctl)

    def repair_numeric_state(self) -> None:
        """After a failed example: back to the snapshot if a state went non-finite, so the
        next example (and the final convergence test) starts from a sane vehicle."""
        g = self.graph
        est, ctl = g.estimator.estimator, g.controller.controller
        if not all(np.all(np.isfinite(a)) for a in (g.plant.state, est.x, est.P, ctl.z)):
            self.restore()

    def set(self, node: str, param: Parameter):
        future = self.clients[node].set_parameters([param])
        self.graph.spin_until(future.done, f'the set_parameters reply of {node}')
        (result,) = future.result().results
        return result

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.graph.step_sim()

    def close(self) -> None:
        self.graph.close()
        self.tester.destroy_node()


@pytest.fixture(scope='module')
def env():
    ctx = Context()
    rclpy.init(context=ctx)
    e = Env(ctx)
    yield e
    e.close()
    rclpy.try_shutdown(context=ctx)


# -- what the node's core holds for a parameter ------------------------------------------------
def effective(graph: Graph, node: str, name: str):
    """The value the node actually uses for ``name`` (None for read-only parameters)."""
    if node == 'plant_sim':
        p = graph.plant
        if name in PLANT_FIELDS:
            return getattr(p.plant_params, name)
        if name in SONAR_FIELDS or name in WINDOW_FIELDS:
            return getattr(p.sonar.params, name)
        if name == 'command_timeout_s':
            return p.command_timeout_s
    elif node == 'range_estimator':
        e = graph.estimator
        if name in FILTER_FIELDS:
            return getattr(e.estimator.params, name)
        if name == 'max_range_variance':
            return e.estimator.params.max_variance[0]
        if hasattr(e, name):
            return getattr(e, name)
    else:
        c = graph.controller
        if name in LAW_FIELDS:
            return getattr(c.controller.params, name)
        if name in ('setpoint', 'estimate_timeout_s'):
            return getattr(c, name)
    return None


def _same(a, b) -> bool:
    if isinstance(a, (float, np.floating)) or isinstance(b, (float, np.floating)):
        a, b = float(a), float(b)
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def expected_ros_value(spec, ptype, value):
    """The value rclpy stores when the set is accepted (after the integer coercions)."""
    if spec.type is float and ptype == T.INTEGER:
        return float(value)
    if spec.type is list and ptype == T.INTEGER_ARRAY:
        return [float(v) for v in value]
    return value


def type_matches(spec, ptype) -> bool:
    allowed = {bool: {T.BOOL}, int: {T.INTEGER}, float: {T.DOUBLE, T.INTEGER},
               str: {T.STRING}, list: {T.DOUBLE_ARRAY, T.INTEGER_ARRAY}}[spec.type]
    return ptype in allowed


def core_objects(graph: Graph):
    return (graph.plant.plant_params, graph.plant.sonar.params,
            graph.estimator.estimator.params, graph.controller.controller.params)


def check_accepted_is_valid(env: Env, node: str, spec, ptype, value) -> None:
    where = f'{node}.{spec.name} = {value!r} ({ptype.name})'
    assert not spec.read_only, f'{where}: a read-only parameter was changed'
    assert type_matches(spec, ptype), f'{where}: accepted a value of the wrong type'
    stored = env.graph.nodes[node].get_parameter(spec.name).value
    v = expected_ros_value(spec, ptype, value)
    if spec.type is float:
        assert isinstance(stored, float) and not math.isnan(stored), where
        if not math.isfinite(stored):
            assert (node, spec.name) in INF_OK, f'{where}: accepted a non-finite value'
        if spec.low is not None:
            assert spec.low <= stored <= spec.high, f'{where}: outside the declared range'
    elif spec.type is int and spec.low is not None:
        assert spec.low <= stored <= spec.high, f'{where}: outside the declared range'
    elif spec.type is list:
        assert all(math.isfinite(t) and t >= 0 for t in stored), \
            f'{where}: accepted non-finite or negative window times'
        assert len(stored) % 2 == 0, f'{where}: accepted an odd number of window times'
    if spec.choices:
        assert stored in spec.choices, where
    assert _same(stored, v) if not isinstance(v, list) else list(stored) == v, where
    eff = effective(env.graph, node, spec.name)
    if spec.type is list:
        pairs = tuple((v[i], v[i + 1]) for i in range(0, len(v), 2) if (v[i], v[i + 1]) != (0, 0))
        assert tuple(tuple(map(float, p)) for p in eff) == pairs, f'{where}: core holds {eff}'
    elif eff is not None:
        assert _same(eff, v), f'{where}: the node uses {eff!r}'
    for obj in core_objects(env.graph):
        dataclasses.replace(obj)          # the core dataclass re-validates what it holds


def assert_numeric_state_finite(graph: Graph, where: str) -> None:
    est, ctl = graph.estimator.estimator, graph.controller.controller
    for label, arr in (('plant.state', graph.plant.state), ('estimator.x', est.x),
                       ('estimator.P', est.P), ('controller.z', ctl.z)):
        assert np.all(np.isfinite(arr)), f'{where}: {label} = {arr} is not finite'


# -- the properties ---------------------------------------------------------------------------
EDGE_CASES = [
    ('plant_sim', 'alpha', T.DOUBLE, 1e300),
    ('plant_sim', 'beta', T.DOUBLE, 1e300),
    ('plant_sim', 'mass', T.DOUBLE, 1e300),
    ('plant_sim', 'max_propeller_speed', T.DOUBLE, math.inf),
    ('plant_sim', 'target_position', T.DOUBLE, 1e300),
    ('plant_sim', 'spike_max', T.DOUBLE, 1e300),
    ('plant_sim', 'dropout_windows', T.DOUBLE_ARRAY, [0.0, 1e300]),
    ('range_estimator', 'process_noise', T.DOUBLE, 1e300),
    ('range_estimator', 'process_noise', T.DOUBLE, 5e-324),
    ('range_estimator', 'measurement_noise', T.DOUBLE, 1e300),
    ('range_estimator', 'measurement_noise', T.DOUBLE, 5e-324),
    ('range_estimator', 'max_range_variance', T.DOUBLE, 1e300),
    ('range_estimator', 'gate_threshold', T.DOUBLE, math.inf),
    ('range_estimator', 'gate_threshold', T.DOUBLE, 0.0),
    ('sliding_mode_controller', 'setpoint', T.DOUBLE, 1e300),
    ('sliding_mode_controller', 'setpoint', T.DOUBLE, math.inf),
    ('sliding_mode_controller', 'alpha_hat', T.DOUBLE, 1e300),
    ('sliding_mode_controller', 'beta_hat', T.DOUBLE, 5e-324),
    ('sliding_mode_controller', 'beta_hat', T.DOUBLE, 1e300),
    ('sliding_mode_controller', 'boundary_layer', T.DOUBLE, 1.0),
    ('plant_sim', 'alpha', T.DOUBLE, 125.0),
    ('plant_sim', 'beta', T.DOUBLE, 30.0),
]


def _event(text: str) -> None:
    try:
        event(text)            # statistics with --hypothesis-show-statistics
    except Exception:  # outside a hypothesis test (the edge-case table)
        pass


def check_batch(env: Env, batch) -> None:
    """Apply the sets through the services, check each reply, step, check the state."""
    try:
        _check_batch(env, batch)
    finally:
        env.repair_numeric_state()


def _check_batch(env: Env, batch) -> None:
    env.restore()
    applied = []
    for (node, spec), (ptype, value) in batch:
        before_ros = env.graph.nodes[node].get_parameter(spec.name).value
        before_core = effective(env.graph, node, spec.name)
        result = env.set(node, Parameter(spec.name, ptype, value))
        where = f'{node}.{spec.name} = {value!r} ({ptype.name})'
        if result.successful:
            check_accepted_is_valid(env, node, spec, ptype, value)
            applied.append(where)
            _event(f'accepted {node}.{spec.name}')
        else:
            _event('refused')
        if not result.successful:
            assert result.reason.strip(), f'{where}: refused without a reason'
            after = env.graph.nodes[node].get_parameter(spec.name).value
            assert _same(after, before_ros) if not isinstance(after, list) \
                else list(after) == list(before_ros), f'{where}: refused but changed'
            assert _same(effective(env.graph, node, spec.name), before_core) \
                if not isinstance(before_core, tuple) else \
                effective(env.graph, node, spec.name) == before_core, \
                f'{where}: refused but the core changed'
    env.run(STEPS_PER_EXAMPLE)
    assert_numeric_state_finite(env.graph, 'after ' + '; '.join(applied or ['no accepted set']))


@pytest.mark.parametrize('node,name,ptype,value', EDGE_CASES,
                         ids=[f'{n}.{k}={v!r}' for n, k, _, v in EDGE_CASES])
def test_edge_values_are_refused_or_valid_and_state_stays_finite(env, node, name, ptype, value):
    check_batch(env, one(node, name, ptype, value))


@settings(derandomize=True, max_examples=300, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(batch=sets)
def test_fuzzed_sets_are_refused_or_valid_and_state_stays_finite(env, batch):
    check_batch(env, batch)


@pytest.mark.parametrize('node,spec', [(n, s) for n, s in ALL_PARAMS if s.read_only],
                         ids=lambda x: x if isinstance(x, str) else x.name)
def test_read_only_parameters_are_always_refused(env, node, spec):
    before = env.graph.nodes[node].get_parameter(spec.name).value
    if spec.type is bool:
        same_type = (T.BOOL, not before)
    elif spec.type is int:
        same_type = (T.INTEGER, int(before) + 1)
    elif spec.type is float:
        same_type = (T.DOUBLE, float(before) * 2 + 1)
    else:
        same_type = (T.STRING, before + 'x')
    for ptype, value in (same_type, (T.DOUBLE, math.nan), (T.STRING, 'x')):
        result = env.set(node, Parameter(spec.name, ptype, value))
        assert not result.successful and result.reason.strip(), (spec.name, value)
        assert env.graph.nodes[node].get_parameter(spec.name).value == before


def test_defaults_restored_through_services_the_loop_converges(env):
    """Runs after the fuzzing: restore every default via the services, then settle."""
    for node, vals in env.defaults.items():
        future = env.clients[node].set_parameters_atomically(
            [Parameter(k, value=v) for k, v in vals.items()])
        env.graph.spin_until(future.done, f'the atomic set reply of {node}')
        assert future.result().result.successful, future.result().result.reason
    assert_numeric_state_finite(env.graph, 'after the fuzzing')
    env.run(int(40.0 * env.scenario.plant_rate_hz))
    plant = env.graph.plant
    x = plant.position - plant.sonar.params.target_position
    assert abs(x - env.scenario.setpoint_m) < 0.05, f'final error {x - env.scenario.setpoint_m}'
    assert env.graph.controller.failsafe_reason is None
