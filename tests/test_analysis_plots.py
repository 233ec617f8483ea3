"""What the analysis and sweep plots draw (:mod:`auv_plant_sim.analysis.plots`,
:mod:`auv_plant_sim.sweep.plots`): the settling bands, the lagged propeller speed from the
recorded thrust, the chi-square interval and the share of NIS inside it, the parameters a bag
shows, and, through matplotlib's object model, that the figures hold them; the sweep axes carry
units and their legends sit outside the data."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pytest

from auv_plant_sim.analysis.plots import (bag_parameters, chi2_interval, fraction_inside,
                                          lagged_propeller_speed, make_figures,
                                          settling_bands, write_plots)
from auv_plant_sim.analysis.series import STATUS_NIS_FIELD, BagSeries, load_series
from auv_plant_sim.metrics.step import segment_metrics, settling_band
from auv_plant_sim.plant.dynamics import bollard_thrust
from auv_plant_sim.scenario.model import SECTIONS, Scenario
from auv_plant_sim.sweep.plots import (FIELD_UNITS, PLOTTED, field_unit, metric_unit,
                                       sweep_figures)
from auv_sonar_servo.return_counts import RETURN_STATUS_TOPIC, STATUS_FIELDS

pytestmark = pytest.mark.pure

E = np.zeros(0)


def series(**kw) -> BagSeries:
    """A BagSeries with empty series but those given."""
    base = dict(name='b', range_t=E, range_z=E, range_var=E, truth_t=E, truth_x=E, truth_v=E,
                est_t=E, est_x=E, est_v=E, est_var=E, est_var_v=E, cmd_t=E, cmd=E,
                state_t=E, state={}, diag_t=E, nis=E, gate=E, estimator_last={},
                estimator_counts={'source': 'none'}, controller_t=E,
                controller_level=np.zeros(0, dtype=int), controller_last={},
                setpoint_topic=None, message_count=0)
    base.update(kw)
    return BagSeries(**base)


def close_all() -> None:
    import matplotlib.pyplot as plt
    plt.close('all')


# -- what is drawn -----------------------------------------------------------------------------

def test_settling_bands_span_each_segment_around_its_setpoint():
    segments = [{'t_start_s': 0.0, 'setpoint_m': -2.0, 'settling_band_m': 0.1,
                 'settling_time_s': 3.0},
                {'t_start_s': 10.0, 'setpoint_m': -1.0, 'settling_band_m': 0.02,
                 'settling_time_s': None}]
    a, b = settling_bands(segments, 20.0)
    assert (a['t0'], a['t1'], b['t0'], b['t1']) == (0.0, 10.0, 10.0, 20.0)
    assert a['low'] == pytest.approx(-2.1) and a['high'] == pytest.approx(-1.9)
    assert b['low'] == pytest.approx(-1.02) and b['high'] == pytest.approx(-0.98)
    assert a['settled_at'] == 3.0 and b['settled_at'] is None
    assert settling_bands(None, 20.0) == [] and settling_bands(segments, None) == []


def test_settling_bands_are_the_bands_the_metrics_use():
    t = np.arange(0.0, 20.0, 0.05)
    x = np.where(t < 10.0, -2.0 + 3.0 * np.exp(-t), -1.0 - 1.0 * np.exp(-(t - 10.0)))
    segs = segment_metrics(t, x, [(0.0, -2.0), (10.0, -1.0)], initial=1.0, noise_std=0.01)
    bands = settling_bands(segs, float(t[-1]))
    for seg, band, step in zip(segs, bands, (-3.0, -1.0 - x[t >= 10.0][0])):
        half, _rule = settling_band(step, 0.01)
        assert band['high'] - seg['setpoint_m'] == pytest.approx(half)
        assert band['settled_at'] == pytest.approx(seg['t_start_s'] + seg['settling_time_s'])


def test_lagged_speed_inverts_the_bollard_thrust():
    beta, mass = 2e-5, 200.0
    # 200 kg * 2e-5 * 400^2 = 640 N is 400 rad/s; negative thrust, negative speed
    assert lagged_propeller_speed(np.array([640.0, -640.0, 0.0]), beta, mass) \
        == pytest.approx([400.0, -400.0, 0.0])
    n = np.array([-350.0, -12.5, 0.0, 3.0, 280.0])
    force = mass * bollard_thrust(n, beta)
    assert lagged_propeller_speed(force, beta, mass) == pytest.approx(n, rel=1e-12)


def test_chi2_interval_of_one_dof_is_the_squared_normal_interval():
    from scipy.stats import chi2, norm
    low, high = chi2_interval()
    assert chi2.cdf(low, 1) == pytest.approx(0.025) and chi2.cdf(high, 1) == pytest.approx(0.975)
    # for one dof, chi2 = z^2 and P(z^2 <= c) = 2 Phi(sqrt(c)) - 1: the bounds are the squared
    # normal quantiles of (1 + 0.025) / 2 and (1 + 0.975) / 2
    assert low == pytest.approx(norm.ppf(0.5125) ** 2)
    assert high == pytest.approx(norm.ppf(0.9875) ** 2)
    assert fraction_inside([0.0005, 0.5, 3.0, 6.0, math.nan], low, high) == 0.5
    assert fraction_inside([math.nan], low, high) is None


def test_bag_parameters_take_only_what_the_bag_shows():
    clipped = series(cmd=np.array([0.0, 250.0, -120.0, 250.0]),
                     state={'n_unlimited': np.array([311.0, -120.0, 90.0])})
    assert bag_parameters(clipped) == {'max_propeller_speed': (250.0, 'commands clipped at it')}
    unclipped = series(cmd=np.array([0.0, 250.0]), state={'n_unlimited': np.array([250.0])})
    assert 'max_propeller_speed' not in bag_parameters(unclipped)
    diag = series(controller_last={'phi': '0.25', 'max_propeller_speed': '300', 'sigma': '1'})
    assert bag_parameters(diag) == {'phi': (0.25, 'controller diagnostics'),
                                    'max_propeller_speed': (300.0, 'controller diagnostics')}


# -- the figures -------------------------------------------------------------------------------

def _run() -> tuple[BagSeries, dict]:
    t = np.arange(0.0, 30.0, 0.05)
    x = np.where(t < 15.0, -2.0 + 3.0 * np.exp(-t), -1.0 - np.exp(-(t - 15.0)))
    n = np.clip(300.0 * np.cos(t), -250.0, 250.0)
    s = series(est_t=t, est_x=x, est_v=np.gradient(x, t), est_var=np.full(t.size, 1e-3),
               cmd_t=t, cmd=n, state_t=t,
               state={'sigma': 0.5 * np.sin(t), 'n_unlimited': 300.0 * np.cos(t)},
               thrust_t=t, thrust_n=200.0 * bollard_thrust(n, 2e-5),
               diag_t=t[::20], nis=np.full(t[::20].size, 0.5), gate=np.full(t[::20].size, 10.83),
               status_t=t, status_nis=np.where(np.arange(t.size) % 4 == 0, 6.0, 0.5))
    segs = segment_metrics(t, x, [(0.0, -2.0), (15.0, -1.0)], initial=1.0)
    return s, {'target_position_m': None, 'segments': segs}


def test_position_axes_hold_the_band_the_step_line_and_the_settling_marks():
    s, m = _run()
    ax = make_figures([(s, m)])['position.png'].axes[0]
    bands = settling_bands(m['segments'], float(s.est_t[-1]))
    polys = [p.get_paths()[0].vertices for p in ax.collections]
    for b in bands:
        assert any(np.isclose(v[:, 1].min(), b['low']) and np.isclose(v[:, 1].max(), b['high'])
                   and np.isclose(v[:, 0].min(), b['t0']) for v in polys)
    step = [ln for ln in ax.get_lines() if ln.get_drawstyle() == 'steps-post']
    assert len(step) == 1 and list(step[0].get_ydata()) == [-2.0, -1.0, -1.0]
    marks = sorted(float(ln.get_xdata()[0]) for ln in ax.get_lines()
                   if ln.get_linestyle() == ':')
    assert marks == pytest.approx(sorted(b['settled_at'] for b in bands))
    close_all()


def test_propeller_axes_hold_limits_and_lagged_speed_or_say_unknown():
    s, m = _run()
    ax = make_figures([(s, m)], params=[{'beta': 2e-5, 'mass': 200.0}])['propeller.png'].axes[0]
    actual = [ln for ln in ax.get_lines() if 'actual' in str(ln.get_label())]
    assert len(actual) == 1 and np.allclose(actual[0].get_ydata(), s.cmd)
    levels = sorted(float(ln.get_ydata()[0]) for ln in ax.get_lines()
                    if len(set(ln.get_ydata())) == 1 and ln.get_linestyle() == '--')
    assert levels == [-250.0, 250.0]            # from the clipped commands
    bare = series(cmd_t=s.cmd_t, cmd=np.zeros(s.cmd_t.size), thrust_t=s.thrust_t,
                  thrust_n=s.thrust_n)
    ax = make_figures([(bare, m)])['propeller.png'].axes[0]
    text = ' '.join(t.get_text() for t in ax.texts)
    assert 'limit unknown' in text and 'actual speed unknown' in text
    assert not [ln for ln in ax.get_lines() if 'actual' in str(ln.get_label())]
    close_all()


def test_sliding_surface_draws_phi_only_when_known():
    s, m = _run()
    ax = make_figures([(s, m)], params=[{'phi': 0.3}])['sliding_surface.png'].axes[0]
    edges = sorted(float(ln.get_ydata()[0]) for ln in ax.get_lines()
                   if ln.get_linestyle() == '--' and len(set(ln.get_ydata())) == 1)
    assert edges == pytest.approx([-0.3, 0.3])
    ax = make_figures([(s, m)])['sliding_surface.png'].axes[0]
    assert 'phi unknown' in ' '.join(t.get_text() for t in ax.texts)
    close_all()


def test_nis_axes_plot_every_innovation_with_the_two_bounds():
    s, m = _run()
    ax = make_figures([(s, m)])['nis.png'].axes[0]
    low, high = chi2_interval()
    flat = {round(float(ln.get_ydata()[0]), 9) for ln in ax.get_lines()
            if ln.get_linestyle() == '-.'}
    assert flat == {round(low, 9), round(high, 9)}
    nis = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith('NIS')]
    assert len(nis) == 1 and len(nis[0].get_ydata()) == s.status_t.size
    assert '75.0 % in the 95 % interval' in nis[0].get_label()    # every 4th at 6 > 5.02
    no_status = series(**{**s.__dict__, 'status_t': E, 'status_nis': E})
    ax = make_figures([(no_status, m)])['nis.png'].axes[0]
    nis = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith('NIS')]
    assert len(nis[0].get_ydata()) == s.diag_t.size and 'diagnostics' in nis[0].get_label()
    close_all()


def test_write_plots_writes_the_files(tmp_path):
    s, m = _run()
    paths = write_plots([(s, m)], tmp_path)
    assert sorted(p.name for p in paths) == ['estimate.png', 'nis.png', 'position.png',
                                             'propeller.png', 'sliding_surface.png']
    assert all(p.stat().st_size > 0 for p in paths)


def test_series_reads_thrust_and_a_per_return_nis(tmp_path):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState, Range
    from auv_msgs_util.rosbag2_mcap import Rosbag2Writer
    bag = tmp_path / 'bag'
    with Rosbag2Writer(bag) as w:
        for topic, kind in (('/sonar/range', 'sensor_msgs/msg/Range'),
                            ('/thruster/thrust', 'geometry_msgs/msg/WrenchStamped'),
                            ('/' + RETURN_STATUS_TOPIC, 'sensor_msgs/msg/JointState')):
            w.add_topic(topic, kind)
        for i in range(5):
            ns = 1_000_000_000 + i * 50_000_000
            r = Range(range=2.0 + i)
            r.header.stamp.sec, r.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            f = WrenchStamped()
            f.header.stamp = r.header.stamp
            f.wrench.force.x, f.wrench.force.y, f.wrench.torque.x = 100.0 * i - 150.0, 7.0, 9.0
            st = JointState(name=list(STATUS_FIELDS),
                            position=[0.0, 1.0, 0.25 * i])
            st.header.stamp = r.header.stamp
            w.write('/sonar/range', serialize_message(r), ns)
            w.write('/thruster/thrust', serialize_message(f), ns)
            w.write('/' + RETURN_STATUS_TOPIC, serialize_message(st), ns)
    s = load_series(bag)
    assert list(s.thrust_n) == [-150.0, -50.0, 50.0, 150.0, 250.0]
    assert s.thrust_t == pytest.approx(1.0 + 0.05 * np.arange(5))
    assert list(s.status_nis) == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert s.estimator_counts['returns'] == 5
    assert STATUS_FIELDS[2] == STATUS_NIS_FIELD   # the node publishes the NIS per return


# -- sweep plots -------------------------------------------------------------------------------

def test_field_units_are_the_units_the_validators_name():
    for name, unit in FIELD_UNITS.items():
        section, field = name.split('.')
        with pytest.raises(Exception) as exc:
            SECTIONS[section](**{field: math.nan})
        msg = str(exc.value)
        assert msg.endswith(f'({unit})') if unit != '1' else not msg.endswith(')'), name
    for section, cls in SECTIONS.items():     # every field whose validator names a unit
        for f in dataclasses.fields(cls):
            if f'{section}.{f.name}' in FIELD_UNITS:
                continue
            try:
                cls(**{f.name: math.nan})
            except TypeError:
                continue
            except Exception as exc:
                assert not str(exc).endswith(')'), f'{section}.{f.name} missing a unit'
    assert field_unit('scenario.duration_s') == 's' and field_unit('scenario.sonar_rate_hz') \
        == 'Hz' and field_unit('estimator.reacquire_count') == ''
    assert metric_unit('late_p2p_m_mean') == 'm' and metric_unit('fraction_stable') == '1'
    assert metric_unit('late_propeller_std_rad_s_sd') == 'rad/s'


def _points(grid: list[tuple[str, list[float]]]) -> pa.Table:
    axes = np.meshgrid(*[np.asarray(v, dtype=float) for _, v in grid], indexing='ij')
    cols = {name: a.ravel() for (name, _), a in zip(grid, axes)}
    k = next(iter(cols.values())).size
    rng = np.random.default_rng(0)
    for col, _label in PLOTTED:
        cols[col] = rng.uniform(0.0, 1.0, k)
        if col.endswith('_mean'):
            cols[col[:-5] + '_sd'] = np.full(k, 0.1)
    cols['fraction_undetermined'] = np.where(np.arange(k) == k - 1, 1.0, 0.0)
    cols['fraction_stable'] = np.where(np.arange(k) < k // 2, 1.0, 0.0)
    return pa.table(cols)


def _inside(fig, legend, ax) -> bool:
    fig.canvas.draw()
    a, b = legend.get_window_extent(), ax.get_window_extent()
    return a.overlaps(b)


def test_sweep_maps_have_units_and_legends_outside():
    grid = [('plant.tau', [0.0, 0.5, 1.0]), ('controller.eta', [0.3, 0.6])]
    spec = SimpleNamespace(grid=grid, random=(), seeds=2)
    figs = sweep_figures(_points(grid), spec, Scenario())
    assert len(figs) == len(PLOTTED)
    fig = figs['map_late_p2p_m_mean.png']
    ax, cbar = fig.axes
    assert ax.get_xlabel() == 'plant.tau [s]' and ax.get_ylabel() == 'controller.eta [m/s^2]'
    assert cbar.get_ylabel().endswith('[m]')
    legend = ax.get_legend()
    assert legend is not None and not _inside(fig, legend, ax)
    close_all()


def test_sweep_lines_have_units_and_one_legend_outside():
    grid = [('controller.phi', [0.1, 0.2, 0.4])]
    spec = SimpleNamespace(grid=grid, random=(), seeds=2)
    fig = sweep_figures(_points(grid), spec, Scenario())['lines.png']
    assert fig.axes[-1].get_xlabel() == 'controller.phi [m/s]'
    assert [a.get_ylabel().rsplit('[', 1)[1] for a in fig.axes] \
        == [f'{metric_unit(c)}]' for c, _ in PLOTTED]
    legends = [a.get_legend() for a in fig.axes if a.get_legend() is not None]
    assert len(legends) == 1 and not any(_inside(fig, legends[0], a) for a in fig.axes)
    close_all()


def test_plottable_is_whether_the_sweep_figures_draw_anything():
    from auv_plant_sim.sweep.plots import import_pyplot, plottable
    phi, tau = ('controller.phi', [0.1, 0.2]), ('plant.tau', [0.0, 1.0])
    cases = [([], False), ([phi], True), ([phi, tau], True),
             ([phi, tau, ('controller.eta', [0.3])], False),
             ([('sonar.noise_model', ['gaussian', 'uniform'])], False)]
    for grid, expected in cases:
        spec = SimpleNamespace(grid=grid, random=(), seeds=2)
        assert plottable(spec) is expected, grid
        figs = sweep_figures(_points(grid) if expected else None, spec, Scenario())
        assert bool(figs) is expected, grid
    random = SimpleNamespace(grid=[phi], random=(('plant.tau', 0.0, 1.0),), seeds=2)
    assert not plottable(random) and sweep_figures(None, random, Scenario()) == {}
    assert import_pyplot().get_backend().lower() == 'agg'
    close_all()
