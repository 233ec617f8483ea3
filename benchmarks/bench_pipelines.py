"""Per-message cost of the pipelines in a node (batch shape ``()``), measured side by side.

(a) ``EstimatorPipeline.step`` (screening, frozen, validity, filter, coast) versus the bare
    ``RangeEstimator.step`` it wraps, on the same returns: the pipeline's own overhead.
(b) ``ControllerPipeline.step`` (period, failsafe, law) versus the bare
    ``SlidingModeController.step``.

Usage: ``.venv/bin/python benchmarks/bench_pipelines.py [--quick]``.
Target: the whole pipeline costs at most 2x the bare core step it wraps.
"""

from __future__ import annotations

import argparse
import math
import time


def _per_call(fn, n: int, repeat: int) -> float:
    best = math.inf
    for r in range(repeat):
        t0 = time.perf_counter()
        fn(n, r)
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def bench(quick: bool) -> list[dict]:
    from auv_sonar_servo.controller_pipeline import ControllerPipeline
    from auv_sonar_servo.estimator_pipeline import EstimatorPipeline, SonarReturn
    from auv_sonar_servo.range_estimator import RangeEstimator, RangeEstimatorParams
    from auv_sonar_servo.sliding_mode import SlidingModeController, SlidingModeParams

    n, repeat = (500, 3) if quick else (5000, 7)
    period = 50_000_000
    ep = RangeEstimatorParams(process_noise=10.0, measurement_noise=0.00774)
    cp = SlidingModeParams()

    def pipe_est(n, r):
        p = EstimatorPipeline(ep)
        for k in range(1, n + 1):
            p.step(SonarReturn(k * period, 5.0 + 0.01 * (k % 7), 0.1, 50.0))

    def bare_est(n, r):
        e = RangeEstimator(ep)
        for k in range(1, n + 1):
            e.step(5.0 + 0.01 * (k % 7), 0.05 if k > 1 else 0.0)

    def pipe_ctl(n, r):
        c = ControllerPipeline(cp, 0.05)
        for k in range(1, n + 1):
            c.step(k * period, k * period, -3.0 + 1e-4 * k, 0.1, -2.0)

    def bare_ctl(n, r):
        c = SlidingModeController(cp)
        for k in range(1, n + 1):
            c.step(-3.0 + 1e-4 * k, 0.1, 0.05, x_com=-2.0)

    rows = []
    for case, pipe, bare in (('estimator', pipe_est, bare_est), ('controller', pipe_ctl, bare_ctl)):
        tp, tb = _per_call(pipe, n, repeat), _per_call(bare, n, repeat)
        rows.append(dict(case=case, calls=n, pipeline_us=tp * 1e6, core_us=tb * 1e6,
                         overhead_us=(tp - tb) * 1e6, ratio=tp / tb, meets_2x=tp / tb <= 2.0))
    return rows


def format_table(result: dict) -> str:
    lines = ['| pipeline | calls | pipeline us/call | core us/call | ratio | <=2x |',
             '|---|---|---|---|---|---|']
    for r in result['rows']:
        lines.append(f"| {r['case']} | {r['calls']} | {r['pipeline_us']:.2f} | "
                     f"{r['core_us']:.2f} | {r['ratio']:.2f}x | "
                     f"{'yes' if r['meets_2x'] else 'NO'} |")
    return '\n'.join(lines)


def run(quick: bool = False) -> dict:
    """Run the pipeline benchmarks; return a JSON-serialisable dict with a ``table`` string."""
    cmd = 'python benchmarks/bench_pipelines.py' + (' --quick' if quick else '')
    result = dict(name='pipelines', quick=quick, command=cmd, rows=bench(quick))
    result['table'] = format_table(result)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='small sizes, for a smoke test')
    args = ap.parse_args(argv)
    print(run(quick=args.quick)['table'])
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
