"""Print the per-scenario numbers of docs/failure_behaviour.md (estimate RMSE, failsafe window,
counts, final error), from the same logged lockstep run the fault tests use.

Usage: ``.venv/bin/python tools/failure_numbers.py [SCENARIO ...]`` (default: every shipped
scenario). Each scenario runs the node graph on sim time in its own private ROS domain.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests'))

from auv_msgs_util.ros_domain import isolate_process  # noqa: E402
from auv_plant_sim.scenario.files import available_scenarios  # noqa: E402


def main(names: list[str]) -> int:
    """Run each scenario and print one line of numbers."""
    lease = isolate_process()   # held until the process ends
    from test_faults import run_logged   # after the domain is chosen: it creates contexts
    for name in names or available_scenarios():
        log = run_logged(name)
        late = log.t >= 1.0
        rmse = float(np.sqrt(np.mean((log.est_x[late] - log.truth[late]) ** 2)))
        fs = log.t[log.failsafe.astype(bool) & (log.t > 0.0)]   # t = 0: no estimate yet
        window = f'{fs.min():.2f}-{fs.max():.2f} s ({fs.size} cycles)' if fs.size else 'none'
        after20 = log.t >= 20.0
        print(f'{name}: estimate RMSE {rmse:.4f} m; max |error| after 20 s '
              f'{float(np.max(np.abs(log.truth[after20] - log.setpoint[after20]))):.3f} m; '
              f'failsafe {window}; counts {log.counts}; screened {log.screened}; '
              f'received {log.received}, processed {log.processed}')
    lease.release()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
