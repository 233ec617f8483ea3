"""``auv-servo run --vehicles N``: real-time factor of one graph of N vehicles on one /clock,
N = 1, 2, 4, 8, side by side (how the graph's cost grows with vehicles).

Usage: ``.venv/bin/python benchmarks/bench_vehicles.py [--quick]`` (or via ``make bench``).
Each N runs the default scenario (60 s; 20 s when quick) on sim time with the EventsExecutor,
without a bag, so the figure is the graph's own cost.
"""

from __future__ import annotations

import os
import sys

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

from auv_plant_sim.scenario.model import load_scenario  # noqa: E402
from auv_plant_sim.graph.run import run_scenario  # noqa: E402

COMMAND = '.venv/bin/python benchmarks/bench_vehicles.py'
FLEET_SIZES = (1, 2, 4, 8)


def run(quick: bool = False) -> dict:
    """Run the default scenario with N vehicles for every N of :data:`FLEET_SIZES`."""
    scenario = load_scenario('paper_step')
    duration = 20.0 if quick else scenario.duration_s
    rows = []
    for n in FLEET_SIZES:
        m = run_scenario(scenario, duration_s=duration, vehicles=n).metrics
        rows.append(dict(vehicles=n, sim_s=m['duration_s'], wall_s=m['wall_time_s'],
                         real_time_factor=m['real_time_factor'],
                         vehicle_steps_per_s=n * m['duration_s'] * scenario.plant_rate_hz
                         / m['wall_time_s'],
                         final_error_m=[v['final_error_m'] for v in m['vehicles']]))
    one = rows[0]['wall_s']
    lines = [f'command: {COMMAND}' + (' (quick)' if quick else ''),
             f'{"vehicles":>8} {"sim s":>6} {"wall s":>7} {"RTF":>7} {"wall / N=1":>10} '
             f'{"per vehicle":>11}']
    for r in rows:
        ratio = r['wall_s'] / one
        lines.append(f'{r["vehicles"]:>8} {r["sim_s"]:6.1f} {r["wall_s"]:7.2f} '
                     f'{r["real_time_factor"]:6.1f}x {ratio:9.2f}x {ratio / r["vehicles"]:10.2f}x')
    return dict(rows=rows, table='\n'.join(lines))


if __name__ == '__main__':
    print(run(quick='--quick' in sys.argv)['table'])
