"""Sonar latency x gain stability map, linear and simulated: writes OUT/latency_map.json and
OUT/latency_map.png.

Linear: the critical latency of the linearised loop per gain ``k = eta/phi`` and mode
(:func:`auv_plant_sim.analysis.latency.critical_latency`). Simulated: the late peak-to-peak of
the position over seeds at each latency and gain; a cell "settles" in the fraction of seeds
whose p2p is at most ``--ratio`` times the zero-latency loop's mean p2p at that gain (the same
seeds). Run from the repository root::

    .venv/bin/python tools/latency_map.py [--scenario sonar_latency] [--k 0.5,1,2]
        [--latency 0,0.2,0.4,0.6,0.8,1.0] [--seeds 8] [--jitter 0.1] [--out out/latency_map]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from auv_msgs_util.errors import UserError
from auv_plant_sim.analysis.latency import critical_latency, simulated_p2p


def _floats(option: str, text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(',')]
    except ValueError:
        raise UserError(f'{option} = {text!r} is not allowed: use V1,V2,...') from None
    if not values or not all(math.isfinite(v) and v >= 0.0 for v in values):
        raise UserError(f'{option} = {text!r} is not allowed: values must be >= 0 and finite')
    return values


def build(scenario: str, ks: list[float], latencies: list[float], seeds: list[int],
          jitter: float, ratio: float, modes: tuple[str, ...] = ('none', 'predictor')) -> dict:
    """The map as a JSON-ready dict."""
    linear = {m: [critical_latency(scenario, mode=m, k=k, latency_max=max(latencies) + 0.5)
                  for k in ks] for m in modes}
    base = simulated_p2p(scenario, 0.0, 'none', ks, seeds)       # zero latency
    ref = base.mean(axis=0)
    sim: dict[str, list[dict]] = {}
    for m in modes:
        sim[m] = []
        for lat in latencies:
            p2p = base if lat == 0.0 else simulated_p2p(scenario, lat, m, ks, seeds,
                                                        jitter=jitter)
            sim[m].append({'latency_s': lat,
                           'p2p_mean_m': p2p.mean(axis=0).tolist(),
                           'p2p_sd_m': p2p.std(axis=0).tolist(),
                           'fraction_settled': (p2p <= ratio * ref).mean(axis=0).tolist()})
    return {'scenario': scenario, 'k_per_s': ks, 'latency_s': latencies, 'jitter_s': jitter,
            'seeds': seeds, 'ratio': ratio, 'zero_latency_p2p_m': ref.tolist(),
            'critical_latency_linear_s': {m: [None if math.isinf(v) else v for v in c]
                                          for m, c in linear.items()},
            'simulated': sim}


def plot(result: dict, path: Path) -> None:
    """One panel per mode: the fraction of seeds settled over latency x k, and the linear
    critical latency per k."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    modes = list(result['simulated'])
    ks, lats = result['k_per_s'], result['latency_s']
    fig, axes = plt.subplots(1, len(modes), figsize=(5.0 * len(modes), 4.0), squeeze=False)
    lat = np.asarray(lats, dtype=float)
    mid = 0.5 * (lat[1:] + lat[:-1])
    edges = np.concatenate(([lat[0] - (mid[0] - lat[0]) if len(lat) > 1 else lat[0] - 0.1],
                            mid, [lat[-1] + (lat[-1] - mid[-1]) if len(lat) > 1
                                  else lat[-1] + 0.1]))
    for ax, m in zip(axes[0], modes):
        frac = np.array([row['fraction_settled'] for row in result['simulated'][m]])
        mesh = ax.pcolormesh(np.arange(len(ks) + 1) - 0.5, edges, frac, vmin=0.0, vmax=1.0,
                             cmap='RdYlGn', shading='flat')
        crit = [np.inf if c is None else c for c in result['critical_latency_linear_s'][m]]
        inside = [i for i, c in enumerate(crit) if c <= edges[-1]]
        ax.plot(inside, [crit[i] for i in inside], 'k-o', label='linear critical latency')
        above = [i for i, c in enumerate(crit) if c > edges[-1]]
        if above:
            ax.plot(above, [edges[-1]] * len(above), 'k^', label='linear: stable beyond')
        ax.set_ylim(edges[0], edges[-1])
        ax.set_xticks(range(len(ks)), [f'{k:g}' for k in ks])
        ax.set_xlabel('k = eta/phi [1/s]')
        ax.set_ylabel('sonar latency [s]')
        ax.set_title(f"{m}: seeds with p2p <= {result['ratio']:g} x zero latency")
        ax.legend(loc='upper right', fontsize=8)
        fig.colorbar(mesh, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='sonar_latency')
    ap.add_argument('--k', default='0.5,1,2')
    ap.add_argument('--latency', default='0,0.2,0.4,0.6,0.8,1.0')
    ap.add_argument('--seeds', type=int, default=8)
    ap.add_argument('--jitter', type=float, default=0.1)
    ap.add_argument('--ratio', type=float, default=1.5)
    ap.add_argument('--out', default='out/latency_map')
    args = ap.parse_args(argv)
    try:
        ks = _floats('--k', args.k)
        lats = sorted(set(_floats('--latency', args.latency)) | {0.0})
        if args.seeds < 1:
            raise UserError(f'--seeds = {args.seeds} is not allowed: must be >= 1')
        result = build(args.scenario, ks, lats, list(range(1, args.seeds + 1)), args.jitter,
                       args.ratio, modes=('none', 'predictor'))
    except UserError as exc:
        print(f'latency_map: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'latency_map.json').write_text(json.dumps(result, indent=1))
    plot(result, out / 'latency_map.png')
    print(f'wrote {out / "latency_map.json"} and {out / "latency_map.png"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
