"""The paper-comparison sections of docs/paper_vs_ours.md and docs/beyond_the_paper.md, from
summary.json.

``make paper-docs`` (= ``python tools/paper_docs.py out/paper/summary.json``) copies
the summary of ``auv-servo reproduce`` to ``docs/paper_summary.json`` and rewrites the text
between the ``<!-- BEGIN paper ... -->`` / ``<!-- END paper ... -->`` markers;
``tests/test_paper_docs.py`` fails when the committed text differs from the rendering of the
committed summary. Pure (no rclpy).
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path
from typing import Any, Mapping

REPO = Path(__file__).resolve().parents[1]
SUMMARY = Path('docs/paper_summary.json')
#: Files and the sections rendered into them.
TARGETS = {Path('docs/paper_vs_ours.md'): ('summary', 'claims', 'robustness', 'stability'),
           Path('docs/beyond_the_paper.md'): ('beyond',)}
COMMAND = ('.venv/bin/auv-servo reproduce --out out/paper && make paper-docs')


def _timing(e: Mapping[str, Any]) -> str:
    """Wall (and CPU) time of the run; the machine's load is not part of the docs."""
    cpu = f", {e['cpu_time_s']:g} s CPU" if 'cpu_time_s' in e else ''
    return f"{e['wall_time_s']:g} s wall{cpu}"


def _begin(section: str) -> str:
    return (f'<!-- BEGIN paper {section}: generated from docs/paper_summary.json by '
            '`make paper-docs`; do not edit -->')


def _end(section: str) -> str:
    return f'<!-- END paper {section} -->'


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell (``|`` escaped)."""
    return text.replace('|', '\\|')


def _num(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return 'never'
    return f'{v:.{digits}f}'


def _ms(stat: Mapping[str, Any], digits: int = 2) -> str:
    """``mean ± sd`` (``never`` when no run gives a finite value; ``k/n`` finite when some)."""
    if stat['mean'] is None:
        return 'never'
    text = _num(stat['mean'], digits)
    if stat['n'] > 1:
        text += f' ± {_num(stat["sd"], digits)}'
    if stat['n_finite'] < stat['n']:
        text += f' ({stat["n_finite"]}/{stat["n"]} finite)'
    return text


_UNITS = {'final_error_ft': ('final error', 'ft', 3), 'overshoot_ft': ('overshoot', 'ft', 2),
          'settling_time_s': ('settling', 's', 1), 'late_p2p_ft': ('late p2p', 'ft', 2),
          'late_rpm_std': ('rpm std', 'rpm', 0), 'window_p2p_last_ft': ('last-window p2p', 'ft', 2),
          'decay_ratio': ('decay ratio', '', 2), 'sigma_end_ft_s': ('final sigma', 'ft/s', 3)}


def _stats_text(claim: Mapping[str, Any]) -> str:
    parts = []
    for key, stat in claim['stats'].items():
        case, metric = key.rsplit('.', 1)       # case names may hold dots, metrics do not
        label, unit, digits = _UNITS.get(metric, (metric, '', 3))
        value = _ms(stat, digits)
        parts.append(f'`{case}` {label} {value}{(" " + unit) if unit and value != "never" else ""}')
    return '; '.join(parts)


def render_claims(summary: Mapping[str, Any]) -> str:
    """The full claims table (docs/paper_vs_ours.md)."""
    e = summary['ensemble']
    lines = [f"Ensembles: {e['seeds']} seeds (from {e['first_seed']}) per noisy case, "
             f"{e['window_s']:g} s per run; noise-free cases are deterministic and run once. "
             f"Verdict `yes` when the claim holds in >= {e['yes_fraction']:.0%} of the seeds, "
             f"`no` at <= {e['no_fraction']:.0%}, else `partly`. The claims' seed ensembles took "
             f"{_timing(e)}.", '',
             '| figure | paper\'s claim | criterion (per seed) | seeds × window | holds | '
             'ensemble statistics (mean ± sd) | verdict |', '|---|---|---|---|---|---|---|']
    for c in summary['claims']:
        lines.append(f"| {c['figure']} | {_cell(c['claim'])} | {_cell(c['criterion'])} | "
                     f"{c['seeds']} × "
                     f"{c['window_s']:g} s | {c['holds_fraction']:.2f} | {_stats_text(c)} | "
                     f"**{c['verdict']}** |")
    a = summary['analytic']
    lines += ['', 'Analytic conditions (computed by `auv_plant_sim.paper.claims` from the '
              'cases):', '',
              f"* Fig. 3: eta = {a['fig3_eta_ft_s2']:g} ft/s² against the drag mismatch "
              f"|δf| = {a['fig3_delta_f_ft_s2']:g} ft/s² (`drag_mismatch`): the no-integral "
              f"offset -φ|δf|/(ηλ1) = {a['fig3_no_integral_offset_ft']:g} ft exists only while "
              f"η > |δf| ({'holds' if a['fig3_eta_exceeds_delta_f'] else 'violated'}).",
              f"* Fig. 8: the anti-windup clamp leaves x̃ = -(|δf| - (η/φ) λ2 z_lim) / "
              f"(λ2 + (η/φ) λ1) = {a['fig8_clamp_offset_ft']:g} ft (`clamp_offset`), zero once "
              f"z_lim exceeds φ|δf|/(ηλ2) = {a['fig8_clamp_threshold_m_s']:g} m s "
              f"(`clamp_threshold`; z_lim = {a['fig8_z_limit_m_s']:g} m s)."]
    return '\n'.join(lines)


def render_robustness(summary: Mapping[str, Any]) -> str:
    """The robustness table: holds fraction of each claim per parameter and factor."""
    r = summary.get('robustness')
    if not r:
        return 'No robustness table in this summary (`--robust-seeds 0`).'
    keys = [c['key'] for c in summary['claims']]
    cols = [f"{v['param']} ×{v['factor']:g}" for v in r['variants']]
    lines = [f"Each assumed parameter at ×{' and ×'.join(f'{f:g}' for f in r['factors'])}, "
             f"{r['seeds']} seeds × {r['window_s']:g} s per noisy case; cells are the fraction "
             'of seeds in which the claim holds (verdict changes against the baseline of the '
             'same size in bold). What each parameter scales:',
             '', ', '.join(f"`{v['param']}`: {v['scales']}" for v in r['variants'][::2]), '',
             '| claim | baseline | ' + ' | '.join(cols) + ' |',
             '|---|---|' + '---|' * len(cols)]
    for k in keys:
        base = r['baseline'][k]
        cells = []
        for v in r['variants']:
            c = v['claims'][k]
            text = f"{c['holds_fraction']:.2f}"
            cells.append(f'**{text}**' if c['verdict'] != base['verdict'] else text)
        lines.append(f"| `{k}` | {base['holds_fraction']:.2f} | " + ' | '.join(cells) + ' |')
    lines.append('| analytic: η > \\|δf\\| (Fig. 3) | '
                 f"{'yes' if summary['analytic']['fig3_eta_exceeds_delta_f'] else 'no'} | "
                 + ' | '.join('yes' if v['analytic']['fig3_eta_exceeds_delta_f'] else '**no**'
                              for v in r['variants']) + ' |')
    lines.append(f"| analytic: Fig. 8 clamp offset [ft] | "
                 f"{summary['analytic']['fig8_clamp_offset_ft']:g} | "
                 + ' | '.join(f"{v['analytic']['fig8_clamp_offset_ft']:g}"
                              for v in r['variants']) + ' |')
    fragile = summary.get('fragile', {})
    robust = [k for k in keys if not fragile.get(k)]
    lines += ['', 'Holds (same verdict) under every variant: '
              + (', '.join(f'`{k}`' for k in robust) or 'none') + '.',
              'Fragile (verdict changes): '
              + ('; '.join(f"`{k}` ({', '.join(v)})" for k, v in fragile.items() if v)
                 or 'none') + '.']
    return '\n'.join(lines)


def render_stability(summary: Mapping[str, Any]) -> str:
    """Critical tau next to the paper's "unstable at 1.0 s" and the noise-free tau runs."""
    s = summary.get('stability')
    if not s:
        return 'No stability section in this summary.'
    runs = s['runs']
    t10, t15, perfect = runs['tau_1.0_fast_filter'], runs['tau_1.5_fast_filter'], \
        runs['tau_1.0_perfect_state']
    w = s['window_s']
    seq = ', '.join(f'{p:.2f}' for p in t10['window_p2p_ft'][2:11])
    return '\n'.join([
        f"* Linearised critical τ of the Fig. 6 loop (`linear_analysis.critical_tau`): "
        f"**{s['critical_tau_fast_filter_s']:.3f} s** with the fast filter, "
        f"**{s['critical_tau_perfect_state_s']:.3f} s** on perfect state; the paper calls "
        f"τ = {s['paper_unstable_tau_s']:g} s unstable.",
        f"* τ = 1.0 s, fast filter, no noise, {s['duration_s']:g} s: p2p per {w:g} s window "
        f"from {2 * w:g} s to {11 * w:g} s: {seq} ft — "
        + ('a slowly decaying oscillation, not a sustained one.'
           if t10['window_p2p_ft'][10] < t10['window_p2p_ft'][2] else 'not decaying.'),
        f"* τ = 1.0 s on perfect state: late p2p {perfect['late_p2p_min_ft']:.2f}"
        f"-{perfect['late_p2p_max_ft']:.2f} ft over the second half, period "
        f"{_num(perfect['period_s'])} s: a limit cycle (critical τ below 1.0 s).",
        f"* τ = 1.5 s, fast filter, no noise: p2p {t15['late_p2p_min_ft']:.2f}-"
        f"{t15['late_p2p_max_ft']:.2f} ft per window over the second half, period "
        f"{_num(t15['period_s'])} s: a bounded limit cycle, not a divergence.",
    ])


def render_summary(summary: Mapping[str, Any]) -> str:
    """The short summary table: claim, ensemble result, verdict."""
    e = summary['ensemble']
    lines = [f"Over {e['seeds']} seeds × {e['window_s']:g} s per noisy case "
             f"(the ensembles of `auv-servo reproduce`: {_timing(e)}):", '',
             "| figure | paper's claim | holds (seeds) | ours | verdict |", '|---|---|---|---|---|']
    for c in summary['claims']:
        lines.append(f"| {c['figure']} | {_cell(c['claim'])} | {c['holds_fraction']:.2f} "
                     f"({c['seeds']}) | {_stats_text(c)} | {c['verdict']} |")
    return '\n'.join(lines)


def _p2p(c: Mapping[str, Any]) -> str:
    """Late p2p ``mean ± sd`` (sd where the summary has it) and the worst seed [ft]."""
    sd = f" ± {c['late_p2p_sd_ft']:.3f}" if 'late_p2p_sd_ft' in c else ''
    return f"{c['late_p2p_mean_ft']:.3f}{sd} (worst {c['late_p2p_max_ft']:.3f})"


def _rpm_std(c: Mapping[str, Any]) -> str:
    sd = f" ± {c['late_rpm_std_sd']:.0f}" if 'late_rpm_std_sd' in c else ''
    return f"{c['late_rpm_std_mean']:.0f}{sd}"


def _settled(c: Mapping[str, Any]) -> str:
    frac = c.get('settled_fraction', 1.0 if c['settled_all'] else None)
    runs = c['runs']
    if frac is None:
        return f"not every one of {runs}"
    worst = (f", worst {c['settling_max_s']:.2f} s" if math.isfinite(c['settling_max_s'])
             else '')
    return f"{round(frac * runs)}/{runs}{worst}"


_LAG_ROWS = [('paper_tau_0.2', "paper's law, τ = 0.2 s (the reference)"),
             ('paper_tau_1.0', "paper's law, τ = 1.0 s"),
             *[(f'compensated_tau_{t}', f'adaptive (prior τ̂ = 1 s), τ = {t} s')
               for t in ('0.5', '1.0', '2.0', '3.0')],
             *[(f'fixed_tau_hat_tau_{t}', f'τ̂ fixed at 1 s, τ = {t} s') for t in ('0.5', '2.0')]]


def render_beyond(summary: Mapping[str, Any]) -> str:
    """The beyond-the-paper ensembles (docs/beyond_the_paper.md): every lag case and the
    chatter trade-off at 100 Hz and at the graph's 20 Hz, each with its seeds and windows."""
    b = summary.get('beyond_the_paper')
    if not b:
        return 'No beyond-the-paper section in this summary (`--beyond-seeds 0`).'
    lag, chat = b['thruster_lag'], b['chatter']
    late = next(iter(lag.values())).get('late_window_s', 10.0)
    lines = [f"{b['seeds']} seeds × {b['window_s']:g} s per case (`beyond.evidence`, the "
             f"paper's setting at 100 Hz); late = the last {late:g} s; settled = inside the "
             '2σ noise band (0.577 ft) to the end.', '',
             '| case | settled (seeds) | late p2p [ft], mean ± sd | late propeller std [rpm] |',
             '|---|---|---|---|']
    for key, label in _LAG_ROWS:
        if key in lag:
            c = lag[key]
            lines.append(f'| {label} | {_settled(c)} | {_p2p(c)} | {_rpm_std(c)} |')
    for key, label in [('paper', "paper's law, no lag"), ('low_chatter', 'low-chatter, no lag')]:
        c = chat[key]
        lines.append(f'| {label} | {_settled(c)} | {_p2p(c)} | {_rpm_std(c)} |')
    p, lc = chat['paper'], chat['low_chatter']
    lines += ['', f"Low-chatter at 100 Hz: propeller std "
              f"{lc['late_rpm_std_mean'] / p['late_rpm_std_mean']:.2f}x, late p2p "
              f"{lc['late_p2p_mean_ft'] / p['late_p2p_mean_ft']:.2f}x the paper's law "
              f"({b['seeds']} seeds × {b['window_s']:g} s)."]
    c20 = b.get('chatter_20hz')
    if c20:
        p, lc = c20['paper'], c20['low_chatter']
        lines.append(
            f"At the graph's 20 Hz (`paper_step` against `beyond_low_chatter`, the same "
            f"{c20['seeds']} noise draws × {c20['window_s']:g} s, late = last "
            f"{c20['late_window_s']:g} s): propeller std {_rpm_std(lc)} vs {_rpm_std(p)} rpm "
            f"= {c20['late_rpm_std_ratio']:.2f}x, late p2p {_p2p(lc)} vs {_p2p(p)} ft = "
            f"{c20['late_p2p_ratio']:.2f}x; low-chatter has the larger late p2p in "
            f"{c20['late_p2p_worse_fraction']:.0%} of the paired seeds.")
    return '\n'.join(lines)


RENDER = {'summary': render_summary, 'claims': render_claims, 'robustness': render_robustness,
          'stability': render_stability, 'beyond': render_beyond}


def rewrite(text: str, summary: Mapping[str, Any], sections: tuple[str, ...]) -> str:
    """``text`` with each section's marked block replaced by its rendering."""
    for section in sections:
        begin, end = _begin(section), _end(section)
        if begin not in text or end not in text:
            raise ValueError(f'markers of section {section!r} not found: add the lines '
                             f'{begin!r} and {end!r}')
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = f'{head}{begin}\n{RENDER[section](summary)}\n{end}{tail}'
    return text


def main(argv: list[str] | None = None) -> int:
    """Copy ``SUMMARY_JSON`` (default: the committed one) into docs/ and rewrite the docs."""
    argv = sys.argv[1:] if argv is None else argv
    src = Path(argv[0]) if argv else REPO / SUMMARY
    try:
        summary = json.loads(src.read_text())
    except (OSError, ValueError) as exc:
        print(f'paper_docs: error: {src}: cannot be read as JSON ({exc})', file=sys.stderr)
        return 2
    if 'claims' not in summary:
        print(f'paper_docs: error: {src}: has no claims (run auv-servo reproduce without '
              '--cases / --no-claims)', file=sys.stderr)
        return 2
    if src.resolve() != (REPO / SUMMARY).resolve():
        shutil.copyfile(src, REPO / SUMMARY)
    for path, sections in TARGETS.items():
        full = REPO / path
        full.write_text(rewrite(full.read_text(), summary, sections))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
