"""Beyond the paper: the ensemble evidence for lag compensation, the disturbance observer and
low-chatter control (Healey et al.'s open problems), from
:func:`~auv_plant_sim.sim.engine.simulate`.

Every case is a paper case (:func:`auv_plant_sim.paper.cases.paper_scenario`: 10 ft step,
current -4 ft/s, 100 Hz sonar and control, unlimited propeller) run ``WINDOW_S`` = 120 s on
a batch of independent sonar noise draws (the batch axis of ``simulate``). Statistics are in
the paper's units (ft, s, rpm). The controller settings are the named ``*_CONTROLLER`` dicts
below (the shipped ``config/scenarios/beyond_*.yaml`` carry the same values).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from auv_plant_sim.metrics.schema import LATE_WINDOW_S
from auv_plant_sim.metrics.step import settling_time
from auv_plant_sim.paper.units import RPM_TO_RAD_S
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.result import SimulationResult
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.paper.cases import FT, KF_FAST_Q, paper_filter, paper_scenario
from auv_plant_sim.paper.parallel import Task, TaskPool
from auv_plant_sim.sim import support

#: Length of every beyond-the-paper run [s].
WINDOW_S = 120.0
#: Settling band of the noisy cases [ft]: 2 sigma of the +-0.5 ft uniform noise.
NOISE_BAND_FT = 2.0 * 0.5 / math.sqrt(3.0)

#: Thruster-lag compensation (prior tau_hat = 1 s, estimated online) with the observer's
#: state; the observer's slower disturbance random walk (q_d 0.001 instead of 0.01 m^2/s^5)
#: lowers the propeller std at plant tau = 2 s from 1.17x to 0.82x the tau = 0.2 s case.
LAG_CONTROLLER: dict[str, Any] = dict(thruster_tau_hat=1.0, thrust_rolloff=0.2,
                                      thruster_tau_adaptive=True, observer_state=True,
                                      observer_process_noise=0.001)
#: Disturbance observer on perfect state (tiny measurement variance), integral action off.
OBSERVER_CONTROLLER: dict[str, Any] = dict(disturbance_observer=True, lambda2=0.0,
                                           observer_measurement_noise=1e-6)
#: Low-chatter control: the observer's input-aware state in the law.
LOW_CHATTER_CONTROLLER: dict[str, Any] = dict(observer_state=True,
                                              observer_measurement_noise=0.0005)


def noisy_case(tau_s: float = 0.2, process_noise: float = KF_FAST_Q,
               **controller: Any) -> Scenario:
    """The paper's Fig. 6 setting (noise +-0.5 ft, current estimate -3 ft/s) for ``WINDOW_S``."""
    sc = paper_scenario('beyond_noisy', f'tau = {tau_s} s, noise +-0.5 ft',
                        current_hat_ft_s=-3.0, noise_ft=0.5, tau_s=tau_s,
                        estimator=paper_filter(process_noise), duration_s=WINDOW_S)
    return sc.replace(controller=sc.controller.replace(**controller)) if controller else sc


def fig3_case(**controller: Any) -> Scenario:
    """The paper's Fig. 3 setting: perfect state, current -4 ft/s estimated as -1 ft/s."""
    sc = paper_scenario('beyond_fig3', 'perfect state, u_cx_hat = -1 ft/s',
                        current_hat_ft_s=-1.0, estimator=None, duration_s=WINDOW_S)
    return sc.replace(controller=sc.controller.replace(**controller)) if controller else sc


def current_step_case(t_step: float = 60.0, step_m_s: float = 0.5,
                      **controller: Any) -> Scenario:
    """Perfect state, current estimate -3 ft/s, a current step of ``step_m_s`` at ``t_step``."""
    sc = paper_scenario('beyond_current_step', 'current step', current_hat_ft_s=-3.0,
                        estimator=None, duration_s=WINDOW_S)
    sc = sc.replace(events=({'t': t_step, 'plant': {'current': sc.plant.current + step_m_s}},))
    return sc.replace(controller=sc.controller.replace(**controller)) if controller else sc


def true_mismatch(result: SimulationResult) -> np.ndarray:
    """The lumped acceleration the law's model misses [m/s^2]: ``alpha_hat u_hat|u_hat| -
    alpha u|u|`` at the simulated speed (the thrust model is exact in these cases)."""
    sc = result.scenario
    u = result.xdot - sc.plant.current
    u_hat = result.xdot - sc.controller.current_hat
    return sc.controller.alpha_hat * u_hat * np.abs(u_hat) - sc.plant.alpha * u * np.abs(u)


def ensemble_stats(result: SimulationResult, band_ft: float = NOISE_BAND_FT) -> dict[str, Any]:
    """Per-run figures over the batch: settling time [s] (inf = never), late p2p [ft], late
    propeller std [rpm] and late total variation per second [rpm/s] (the wear figure), over
    the late window :data:`~auv_plant_sim.metrics.schema.LATE_WINDOW_S`."""
    t = result.t
    x = np.asarray(result.x) / FT
    err = x - result.scenario.setpoint_m / FT
    late = t >= t[-1] - LATE_WINDOW_S
    n_rpm = np.asarray(result.n) / RPM_TO_RAD_S
    err2 = err.reshape(len(t), -1)
    settle = np.array([s if s is not None else np.inf for s in
                       (settling_time(t, err2[:, i], band_ft) for i in range(err2.shape[1]))])
    return {
        'settling_s': settle.reshape(err.shape[1:]),
        'late_p2p_ft': np.ptp(x[late], axis=0),
        'late_rpm_std': np.std(n_rpm[late], axis=0),
        'late_rpm_tv_per_s': np.sum(np.abs(np.diff(n_rpm[late], axis=0)), axis=0) / LATE_WINDOW_S,
    }


def summary(stats: dict[str, Any]) -> dict[str, float]:
    """Ensemble summary of :func:`ensemble_stats`: the runs, the fraction that settles, worst
    settling, worst, mean and sd of the late p2p, mean and sd of the propeller std and mean
    total variation (rounded for ``summary.json``; the late window is ``late_window_s``)."""
    return {
        'runs': int(np.size(stats['settling_s'])),
        'late_window_s': LATE_WINDOW_S,
        'settled_all': bool(np.all(np.isfinite(stats['settling_s']))),
        'settled_fraction': round(float(np.mean(np.isfinite(stats['settling_s']))), 4),
        'settling_max_s': round(float(np.max(stats['settling_s'])), 2),
        'late_p2p_max_ft': round(float(np.max(stats['late_p2p_ft'])), 4),
        'late_p2p_mean_ft': round(float(np.mean(stats['late_p2p_ft'])), 4),
        'late_p2p_sd_ft': round(float(np.std(stats['late_p2p_ft'])), 4),
        'late_rpm_std_mean': round(float(np.mean(stats['late_rpm_std'])), 1),
        'late_rpm_std_sd': round(float(np.std(stats['late_rpm_std'])), 1),
        'late_rpm_tv_per_s_mean': round(float(np.mean(stats['late_rpm_tv_per_s'])), 0),
    }


#: The histories the ensembles keep (their :func:`ensemble_stats` and figures read these).
ENSEMBLE_RECORD = ('x', 'n')
#: The histories the deterministic observer runs keep (final error, true mismatch, d_hat).
OBSERVER_RECORD = ('x', 'xdot', 'd_hat')


def numpy_reason(scenario: Scenario, record: tuple[str, ...] = ENSEMBLE_RECORD) -> str | None:
    """Why :func:`run` takes the numpy path for ``scenario`` (the feature
    :func:`~auv_plant_sim.sim.support.unsupported` names), None when it compiles it."""
    return support.unsupported(scenario, record)


def run(scenario: Scenario, batch_shape: tuple[int, ...] = (),
        record: tuple[str, ...] = ENSEMBLE_RECORD, seed: int | None = None) -> SimulationResult:
    """``simulate(scenario, batch_shape, seed=seed)`` keeping only the ``record`` histories,
    through the compiled loop where it runs ``scenario`` (:func:`numpy_reason`), else the
    numpy path; those histories expanded to every plant tick, the same values bit for bit as
    ``record=True`` (the others hold their final sample)."""
    engine = 'numpy' if numpy_reason(scenario, record) else 'compiled'
    r = simulate(scenario, batch_shape, record=record, seed=seed, engine=engine)
    expanded: dict[str, Any] = {k: r.history(k) for k in r.every}
    return dataclasses.replace(r, every={}, **expanded)


def run_ensemble(scenario: Scenario, seeds: int, seed: int = 1) -> dict[str, Any]:
    """Simulate ``scenario`` on ``seeds`` noise draws and return its :func:`ensemble_stats`."""
    return ensemble_stats(run(scenario, (seeds,), seed=seed))


def retrim_time(result: SimulationResult, t_step: float, band_ft: float = 0.05) -> float:
    """Time after ``t_step`` [s] until the position error stays within ``band_ft``."""
    after = result.t >= t_step
    err = (np.asarray(result.x)[after] - result.scenario.setpoint_m) / FT
    s = settling_time(result.t[after] - t_step, err, band_ft)
    return math.inf if s is None else float(s)


def _round(v: float, digits: int = 4) -> float | None:
    return round(float(v), digits) if math.isfinite(v) else None


#: Run of :func:`plan`: (scenario, batch shape, histories kept, seed or None).
RunArgs = tuple[Scenario, tuple[int, ...], tuple[str, ...], 'int | None']


def _lag_runs() -> list[tuple[str, Scenario]]:
    fixed = dict(LAG_CONTROLLER, thruster_tau_adaptive=False)
    return [('paper_tau_0.2', noisy_case(0.2)), ('paper_tau_1.0', noisy_case(1.0)),
            *[(f'compensated_tau_{tau}', noisy_case(tau, **LAG_CONTROLLER))
              for tau in (0.5, 1.0, 2.0, 3.0)],
            *[(f'fixed_tau_hat_tau_{tau}', noisy_case(tau, **fixed)) for tau in (0.5, 2.0)]]


def _observer_runs() -> list[tuple[str, dict[str, Any]]]:
    return [('paper_no_integral', dict(lambda2=0.0)),
            ('observer_no_integral', OBSERVER_CONTROLLER),
            ('paper_no_integral_eta_half', dict(lambda2=0.0, eta=0.5 * FT)),
            ('observer_no_integral_eta_half', dict(OBSERVER_CONTROLLER, eta=0.5 * FT))]


def _current_step_runs() -> list[tuple[str, dict[str, Any]]]:
    return [('paper_integral', {}), ('observer_integral', OBSERVER_CONTROLLER | {'lambda2': 1.0}),
            ('observer_no_integral', OBSERVER_CONTROLLER)]


def plan(seeds: int, window_s: float = WINDOW_S) -> dict[str, RunArgs]:
    """Every run of :func:`evidence` by its key in the figures' results: the arguments of
    :func:`run` (``window_s`` [s] long; the current steps at half of it)."""
    from auv_plant_sim.scenario.model import load_scenario
    runs: dict[str, RunArgs] = {}
    for key, sc in _lag_runs():
        runs[key] = (sc.replace(duration_s=window_s), (seeds,), ENSEMBLE_RECORD, None)
    for key, ctl in _observer_runs():
        runs[key] = (fig3_case(**ctl).replace(duration_s=window_s), (), OBSERVER_RECORD, None)
    for key, ctl in _current_step_runs():
        runs[f'current_step_{key}'] = (current_step_case(window_s / 2.0, **ctl).replace(
            duration_s=window_s), (), ('x',), None)
    for key, ctl in [('paper', {}), ('low_chatter', LOW_CHATTER_CONTROLLER)]:
        runs[f'chatter_{key}'] = (noisy_case(0.0, **ctl).replace(duration_s=window_s),
                                  (seeds,), ENSEMBLE_RECORD, None)
    for key, name in CHATTER_20HZ_CASES:
        runs[f'chatter_20hz_{key}'] = (load_scenario(name).replace(duration_s=window_s),
                                       (seeds,), ENSEMBLE_RECORD, 1)
    return runs


def submit(seeds: int, pool: TaskPool, window_s: float = WINDOW_S) -> dict[str, Task[Any]]:
    """Queue every run of :func:`plan` on ``pool``, the longest first: the numpy path's
    (:func:`numpy_reason`) before the compiled loop's, larger batches first, else in
    :func:`plan`'s order."""
    runs = plan(seeds, window_s)
    order = sorted(runs, key=lambda k: (numpy_reason(runs[k][0], runs[k][2]) is None,
                                        -math.prod(runs[k][1])))
    return {key: pool.submit(run, *runs[key]) for key in order}


def evidence(seeds: int = 32, progress: bool = False, *, pool: TaskPool | None = None,
             window_s: float = WINDOW_S,
             tasks: dict[str, Task[Any]] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run every beyond-the-paper case of ``seeds`` seeds for ``window_s`` [s]; return
    (summary dict, results for the figures). The runs go on ``pool`` (default: this process),
    or are ``tasks`` that :func:`submit` queued with the same arguments."""
    def say(msg: str) -> None:
        if progress:
            import sys
            print(msg, file=sys.stderr, flush=True)

    if tasks is None:
        tasks = submit(seeds, TaskPool(1) if pool is None else pool, window_s)
    out: dict[str, Any] = {'seeds': seeds, 'window_s': window_s}
    res: dict[str, Any] = {}
    # 1. Thruster lag (Fig. 6 setting).
    lag: dict[str, Any] = {}
    for key, _ in _lag_runs():
        r = res[key] = tasks[key].result()
        lag[key] = summary(ensemble_stats(r))
        say(f'beyond: {key}')
    out['thruster_lag'] = lag
    # 2. Disturbance observer (Fig. 3 setting, perfect state, deterministic).
    obs: dict[str, Any] = {}
    for key, _ in _observer_runs():
        r = res[key] = tasks[key].result()
        entry = {'final_error_ft': _round((r.x[-1] - r.scenario.setpoint_m) / FT)}
        if r.scenario.controller.observer_on:
            d_true = true_mismatch(r)
            rel = np.abs(r.d_hat - d_true) / np.abs(d_true)
            outside = np.nonzero(~(rel <= 0.1))[0]
            entry['d_hat_final_ft_s2'] = _round(r.d_hat[-1] / FT)
            entry['true_mismatch_final_ft_s2'] = _round(d_true[-1] / FT)
            entry['d_hat_within_10pct_after_s'] = _round(
                r.t[outside[-1]] if len(outside) else 0.0, 2)
        obs[key] = entry
        say(f'beyond: {key}')
    for key, _ in _current_step_runs():
        r = res[f'current_step_{key}'] = tasks[f'current_step_{key}'].result()
        obs[f'current_step_{key}_retrim_s'] = _round(retrim_time(r, window_s / 2.0), 2)
    out['observer'] = obs
    # 3. Chatter (Fig. 5 setting, no lag).
    chat: dict[str, Any] = {}
    for key in ('paper', 'low_chatter'):
        r = res[f'chatter_{key}'] = tasks[f'chatter_{key}'].result()
        chat[key] = summary(ensemble_stats(r))
        say(f'beyond: chatter {key}')
    out['chatter'] = chat
    runs20 = {key: tasks[f'chatter_20hz_{key}'].result() for key, _ in CHATTER_20HZ_CASES}
    res.update({f'chatter_20hz_{key}': r for key, r in runs20.items()})
    out['chatter_20hz'] = chatter_20hz_summary(seeds, runs20, window_s)
    say('beyond: chatter at 20 Hz')
    # 4. The stability maps are `auv-servo sweep` runs (docs/beyond_the_paper.md).
    return out, res


#: The 20 Hz chatter pair: key -> shipped scenario (``config/scenarios``).
CHATTER_20HZ_CASES = (('paper', 'paper_step'), ('low_chatter', 'beyond_low_chatter'))


def chatter_20hz(seeds: int, res: dict[str, Any] | None = None,
                 duration_s: float = WINDOW_S) -> dict[str, Any]:
    """The low-chatter trade-off at the graph's 20 Hz: ``paper_step`` against
    ``beyond_low_chatter`` (``config/scenarios``) on the same ``seeds`` noise draws for
    ``duration_s`` [s]: :func:`chatter_20hz_summary` of their runs (kept in ``res`` as
    ``chatter_20hz_<key>`` when given)."""
    from auv_plant_sim.scenario.model import load_scenario
    runs = {key: run(load_scenario(name).replace(duration_s=duration_s), (seeds,), seed=1)
            for key, name in CHATTER_20HZ_CASES}
    if res is not None:
        res.update({f'chatter_20hz_{key}': r for key, r in runs.items()})
    return chatter_20hz_summary(seeds, runs, duration_s)


def chatter_20hz_summary(seeds: int, runs: dict[str, SimulationResult],
                         duration_s: float) -> dict[str, Any]:
    """The 20 Hz trade-off of the runs ``{'paper': ..., 'low_chatter': ...}`` of ``seeds``
    seeds for ``duration_s`` [s]: each one's :func:`summary`, the ratios of the ensemble means
    (late p2p, propeller std) and the fraction of paired seeds in which low-chatter control
    has the larger late p2p."""
    stats = {key: ensemble_stats(r) for key, r in runs.items()}
    p2p = {k: v['late_p2p_ft'] for k, v in stats.items()}
    rpm = {k: v['late_rpm_std'] for k, v in stats.items()}
    return {
        'seeds': seeds, 'window_s': duration_s, 'late_window_s': LATE_WINDOW_S,
        'paper': summary(stats['paper']), 'low_chatter': summary(stats['low_chatter']),
        'late_p2p_ratio': round(float(np.mean(p2p['low_chatter']) / np.mean(p2p['paper'])), 3),
        'late_rpm_std_ratio': round(float(np.mean(rpm['low_chatter'])
                                          / np.mean(rpm['paper'])), 3),
        'late_p2p_worse_fraction': round(float(np.mean(p2p['low_chatter'] > p2p['paper'])), 4),
    }


def _pos_ft(r: SimulationResult, i: int | None = 0) -> np.ndarray:
    x = np.asarray(r.x) if i is None or np.ndim(r.x) == 1 else np.asarray(r.x)[:, i]
    return (x - x[0]) / FT


def _rpm(r: SimulationResult, i: int | None = 0) -> np.ndarray:
    n = np.asarray(r.n) if i is None or np.ndim(r.n) == 1 else np.asarray(r.n)[:, i]
    return n / RPM_TO_RAD_S


def draw_figures(res: dict[str, Any], out_dir: Any) -> list[Any]:
    """Write ``beyond_fig6.png`` (lag), ``beyond_fig3.png`` (observer) and ``beyond_fig5.png``
    (chatter) from :func:`evidence`'s results (first seed of each ensemble)."""
    from pathlib import Path
    from auv_plant_sim.paper.figures import new_figure
    out_dir = Path(out_dir)
    written = []
    panels = {
        'beyond_fig6': ('Beyond Fig. 6: thruster lag tau = 1.0 s, noise +-0.5 ft (seed 1)',
                        [('paper_tau_1.0', "paper's law"),
                         ('compensated_tau_1.0', r'adaptive compensation, prior $\hat\tau$ = 1 s'),
                         ('compensated_tau_2.0', 'the same on a plant with tau = 2.0 s'),
                         ('paper_tau_0.2', "paper's law, tau = 0.2 s")]),
        'beyond_fig5': ('Beyond Fig. 5: chatter at noise +-0.5 ft (seed 1)',
                        [('chatter_paper', "paper's law"),
                         ('chatter_low_chatter', 'low-chatter (observer state)')]),
    }
    for name, (title, runs) in panels.items():
        fig, ax = new_figure(2)
        for key, label in runs:
            ax[0, 0].plot(res[key].t, _pos_ft(res[key]), lw=1.1, label=label)
            ax[1, 0].plot(res[key].t, _rpm(res[key]), lw=0.7, label=label)
        ax[0, 0].set_ylabel('position x [ft]')
        ax[0, 0].set_title(title)
        ax[0, 0].legend(loc='lower right', fontsize=8)
        ax[1, 0].set_ylabel('propeller speed n [rpm]')
        ax[1, 0].set_xlabel('time [s]')
        path = out_dir / f'{name}.png'
        fig.savefig(path, dpi=110, metadata={'Software': None})
        written.append(path)
    fig, ax = new_figure(2)
    for key, label in [('paper_no_integral', r"paper's law, $\lambda_2$ = 0"),
                       ('observer_no_integral', r'observer, $\lambda_2$ = 0'),
                       ('paper_no_integral_eta_half', r"paper's law, $\lambda_2$ = 0, $\eta/2$"),
                       ('observer_no_integral_eta_half', r'observer, $\lambda_2$ = 0, $\eta/2$')]:
        ax[0, 0].plot(res[key].t, _pos_ft(res[key], None), lw=1.1, label=label)
    r = res['observer_no_integral']
    ax[0, 0].set_ylim(-2.0, 14.0)
    ax[0, 0].set_ylabel('position x [ft]')
    ax[0, 0].set_title(r'Beyond Fig. 3: $u_{cx}$ = -4 ft/s, $\hat u_{cx}$ = -1 ft/s, '
                       'perfect state, disturbance observer')
    ax[0, 0].legend(loc='lower right', fontsize=8)
    ax[1, 0].plot(r.t, r.d_hat / FT, label=r'$\hat d$')
    ax[1, 0].plot(r.t, true_mismatch(r) / FT, ls='--', label='true mismatch')
    ax[1, 0].set_ylabel(r'disturbance [ft/s$^2$]')
    ax[1, 0].set_xlabel('time [s]')
    ax[1, 0].legend(fontsize=8)
    path = out_dir / 'beyond_fig3.png'
    fig.savefig(path, dpi=110, metadata={'Software': None})
    written.append(path)
    return written
