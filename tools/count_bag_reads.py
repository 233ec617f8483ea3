"""Count how often each bag command reads its input bag's data (not a timing benchmark).

Every data read of the bag modules maps the file (``mmap.mmap``); this wraps it and counts
the mappings of the input file for ``auv-servo bag info``, ``bag repair`` (complete and
truncated bag), ``reestimate`` and ``play``. ``--src DIR`` runs another checkout's
``src/`` (e.g. the code before a change, exported with ``git archive``). Run::

    AMENT_PREFIX_PATH=.venv ROS_DOMAIN_ID=28 .venv/bin/python tools/count_bag_reads.py \
        [--src DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import mmap
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path

T0 = 1_700_000_000_000_000_000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--src', default=str(Path(__file__).resolve().parents[1] / 'src'),
                    help='the src/ folder whose packages to run (default: this checkout)')
    args = ap.parse_args()
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    for sub in ('auv_msgs_util', 'auv_sonar_servo', 'auv_plant_sim'):
        sys.path.insert(0, str(Path(args.src) / sub))
    reads: Counter = Counter()
    real = mmap.mmap

    def counting(fileno: int, *a, **k):
        reads[Path(os.readlink(f'/proc/self/fd/{fileno}')).name] += 1
        return real(fileno, *a, **k)

    mmap.mmap = counting  # type: ignore[misc]
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Range

    from auv_msgs_util import player
    from auv_msgs_util.rosbag2_mcap import Rosbag2Writer
    from auv_plant_sim import cli

    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'b'
        with Rosbag2Writer(bag, chunk_size=2048) as w:
            w.add_topic('/sonar/range', 'sensor_msgs/msg/Range')
            for i in range(400):
                m = Range()
                m.header.stamp.sec, m.header.stamp.nanosec = 100 + i // 10, i % 10 * 10**8
                m.min_range, m.max_range, m.range = 0.5, 30.0, 10.0 + 0.01 * i
                w.write('/sonar/range', serialize_message(m), T0 + i * 10**8)
        f = bag / 'b_0.mcap'
        steps = [('bag info', lambda: cli.main(['bag', 'info', str(bag)])),
                 ('reestimate', lambda: cli.main(['reestimate', str(bag), '--out',
                                                  str(Path(tmp) / 're')])),
                 ('play --rate 0', lambda: player.main([str(bag), '--rate', '0',
                                                        '--delay', '0'])),
                 ('bag repair (complete bag)', lambda: cli.main(['bag', 'repair', str(bag)])),
                 ('bag repair (truncated bag)',
                  lambda: (f.write_bytes(f.read_bytes()[:-300]),
                           cli.main(['bag', 'repair', str(bag)]))[1])]
        rows = []
        for name, step in steps:
            reads.clear()
            with contextlib.redirect_stdout(io.StringIO()):
                rc = step()
            rows.append((name, reads[f.name], rc))
    print(f'data reads of the input bag ({args.src})')
    for name, n, rc in rows:
        print(f'  {name:<28} {n}  (exit {rc})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
