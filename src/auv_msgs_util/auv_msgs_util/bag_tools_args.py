"""The arguments of ``auv-servo bag info`` and ``auv-servo bag repair``
(:mod:`auv_msgs_util.bag_tools` runs them).

Light (the standard library only), so ``auv-servo --help`` builds this parser without
importing the bag modules.
"""

from __future__ import annotations

import argparse

__all__ = ['add_arguments']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-sub-commands ``info`` and ``repair``."""
    sub = parser.add_subparsers(dest='bag_command', metavar='ACTION', required=True)
    p = sub.add_parser('info', help='topics, types, message counts and duration of a bag',
                       description='topics, types, message counts and duration of a bag')
    p.add_argument('bag', metavar='BAG', help='bag folder or .mcap file')
    p = sub.add_parser(
        'repair', help='recover every intact message of a damaged or truncated bag (the '
                       'original is kept)',
        description='Recover a damaged or truncated bag (a killed recorder, a bit flip, a bad '
                    'record). Every intact chunk is kept: a chunk that fails its CRC or does '
                    'not decompress is dropped whole, after a damaged record the scan resumes '
                    'at the next intact chunk, a cut tail is dropped; what was dropped is '
                    'printed per topic (message count and log-time range). A damaged .mcap '
                    'is rewritten complete and its original kept beside it as '
                    '<file>.mcap.damaged (a replaced metadata.yaml as metadata.yaml.damaged); '
                    'with --out DIR the repaired bag goes to DIR and BAG is only read. A bag '
                    'that reads cleanly is left untouched ("nothing to repair"). Split bags '
                    '(several .mcap files) are repaired file by file, metadata.yaml rewritten '
                    'to match what was kept.')
    p.add_argument('bag', metavar='BAG', help='bag folder or .mcap file')
    p.add_argument('--out', metavar='DIR', default=None,
                   help='write the repaired bag to this new folder and leave BAG untouched '
                        '(default: repair in place, keeping each original as *.damaged)')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing bag in DIR (default: refuse)')
