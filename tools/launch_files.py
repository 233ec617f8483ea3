"""Write the packages' launch files from their bringup descriptions.

``python tools/launch_files.py`` writes ``src/auv_sonar_servo/launch/servo.launch.py``
(:data:`auv_sonar_servo.bringup.SERVO_LAUNCH_FILE`) and ``src/auv_plant_sim/launch/
sim.launch.py`` (:data:`auv_plant_sim.graph.bringup.SIM_LAUNCH_FILE`); ``--check`` only
compares and exits 1 when a file has drifted (``tests/test_bringup.py`` fails on a drift too).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

ROOT = Path(__file__).resolve().parents[1]


def launch_files() -> dict[Path, str]:
    """Each launch file's path in the repository and the text its description generates."""
    from auv_plant_sim.graph.bringup import SIM_LAUNCH_FILE
    from auv_sonar_servo.bringup import SERVO_LAUNCH_FILE
    return {ROOT / 'src' / 'auv_sonar_servo' / SERVO_LAUNCH_FILE[0]: SERVO_LAUNCH_FILE[1],
            ROOT / 'src' / 'auv_plant_sim' / SIM_LAUNCH_FILE[0]: SIM_LAUNCH_FILE[1]}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--check', action='store_true', help='compare only; exit 1 on a drift')
    args = ap.parse_args(argv)
    drifted = []
    for path, text in launch_files().items():
        if path.is_file() and path.read_text() == text:
            continue
        drifted.append(path)
        if not args.check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f'wrote {path.relative_to(ROOT)}')
    if args.check and drifted:
        print('launch files differ from their descriptions (python tools/launch_files.py): '
              + ', '.join(str(p.relative_to(ROOT)) for p in drifted), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
