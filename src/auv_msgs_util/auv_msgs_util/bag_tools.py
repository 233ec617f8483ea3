"""``auv-servo bag info BAG`` and ``auv-servo bag repair BAG``."""

from __future__ import annotations

import argparse

from auv_msgs_util.errors import UserError
from auv_msgs_util.rosbag2_mcap import BagError, read_bag_info, repair_bag

__all__ = ['BagToolError', 'add_arguments', 'run']


class BagToolError(UserError):
    """Bad bag input (one-line message, exit 2)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-sub-commands ``info`` and ``repair``."""
    sub = parser.add_subparsers(dest='bag_command', metavar='ACTION', required=True)
    p = sub.add_parser('info', help='topics, types, message counts and duration of a bag',
                       description='topics, types, message counts and duration of a bag')
    p.add_argument('bag', metavar='BAG', help='bag folder or .mcap file')
    p.set_defaults(_bag_action=_info)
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
    p.set_defaults(_bag_action=_repair)


def _info(args: argparse.Namespace) -> int:
    info = read_bag_info(args.bag)
    rows = [(t.name, t.type_name, str(t.message_count)) for t in
            sorted(info.topics.values(), key=lambda t: t.name)]
    head = ('topic', 'type', 'count')
    w = [max(len(r[i]) for r in rows + [head]) for i in range(3)]
    print(f'bag:       {info.path}')
    print(f'files:     {", ".join(f.name for f in info.mcap_files)}')
    print(f'messages:  {info.message_count}')
    print(f'duration:  {info.duration_ns * 1e-9:.3f} s '
          f'(start {info.start_ns * 1e-9:.3f} s, end {info.end_ns * 1e-9:.3f} s)')
    print(f'complete:  {"yes" if info.complete else "no"}')
    print()
    print(f'{head[0]:<{w[0]}}  {head[1]:<{w[1]}}  {head[2]:>{w[2]}}')
    print(f'{"-" * w[0]}  {"-" * w[1]}  {"-" * w[2]}')
    for r in rows:
        print(f'{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:>{w[2]}}')
    return 0


def _repair(args: argparse.Namespace) -> int:
    report = repair_bag(args.bag, out=args.out, overwrite=args.overwrite)
    print(str(report))
    return 0


def run(args: argparse.Namespace) -> int:
    """``auv-servo bag ...``."""
    try:
        return args._bag_action(args)
    except BagError as exc:
        raise BagToolError(str(exc).splitlines()[0] if str(exc) else 'bad bag') from None
