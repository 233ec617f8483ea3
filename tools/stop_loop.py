"""Stop the three node executables together, again and again, and count how each one ended.

Each stop starts ``plant_sim``, ``range_estimator`` and ``sliding_mode_controller`` (their
``config/`` files, a ROS domain no other process uses), lets them run 3-5.8 s, sends all three
SIGTERM at once and waits 10 s. A process then has exited 0 (a clean stop), exited 1 with the
exit watchdog's ``Timeout (0:00:05)!`` line (node_main.arm_exit_watchdog ended a teardown held
by the middleware: docs/nodes.md, "Stopping a node"), exited otherwise, or is still alive (a
hang: its native stacks from ``gdb`` where installed, then SIGKILL). The stderr of every stop that
was not clean, and any gdb output, is kept in ``--out``. Slow (about 5 s a stop) and not part of
``make bench``.

Usage: ``.venv/bin/python tools/stop_loop.py [--stops N] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
NODES = ('plant_sim', 'range_estimator', 'sliding_mode_controller')
WAIT_S = 10.0


def one_stop(k: int, out: Path) -> dict[str, str]:
    """Start the three nodes, stop them together; how each ended (``clean``, ``watchdog``,
    ``exit N`` or ``hung``)."""
    procs = {}
    for name in NODES:
        with open(out / f'{k:04d}_{name}.err', 'wb') as err:
            procs[name] = subprocess.Popen(
                [str(BIN / name), '--ros-args', '--params-file', str(ROOT / 'config' /
                                                                     f'{name}.yaml')],
                stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        procs['plant_sim'].wait(timeout=3 + (k % 5) * 0.7)   # (it should not exit by itself)
    except subprocess.TimeoutExpired:
        pass
    for p in procs.values():
        p.send_signal(signal.SIGTERM)
    ended = {}
    for name, p in procs.items():
        log = out / f'{k:04d}_{name}.err'
        try:
            code = p.wait(timeout=WAIT_S)
        except subprocess.TimeoutExpired:
            if shutil.which('gdb'):
                r = subprocess.run(['gdb', '-p', str(p.pid), '-batch', '-ex',
                                    'thread apply all bt 30'], capture_output=True, text=True,
                                   timeout=120)
                log.with_suffix('.gdb').write_text(r.stdout + r.stderr)
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            ended[name] = 'hung'
            continue
        text = log.read_text(errors='replace')
        ended[name] = ('clean' if code == 0 else
                       'watchdog' if code == 1 and 'Timeout (' in text else f'exit {code}')
        if ended[name] == 'clean':
            log.unlink()
    return ended


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--stops', type=int, default=150, help='how many stops (default 150)')
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'stop_loop',
                   help='where the logs of stops that were not clean go')
    args = p.parse_args(argv)
    if args.stops < 1:
        p.error(f'--stops {args.stops} is not allowed: must be >= 1')
    args.out.mkdir(parents=True, exist_ok=True)
    tally: Counter[str] = Counter()
    for k in range(args.stops):
        ended = one_stop(k, args.out)
        tally.update(ended.values())
        odd = {n: e for n, e in ended.items() if e != 'clean'}
        if odd:
            print(f'stop {k}: {odd}', flush=True)
    print(f'command: .venv/bin/python tools/stop_loop.py --stops {args.stops}\n'
          f'{args.stops} stops of the three nodes together, {3 * args.stops} process exits: '
          + ', '.join(f'{n} {what}' for what, n in sorted(tally.items()))
          + f'; logs of the others in {args.out}')
    return 0 if tally['hung'] == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
