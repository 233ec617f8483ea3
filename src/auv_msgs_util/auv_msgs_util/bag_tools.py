"""``auv-servo bag info BAG`` and ``auv-servo bag repair BAG`` (their arguments:
:mod:`auv_msgs_util.bag_tools_args`)."""

from __future__ import annotations

import argparse

from auv_msgs_util.bag_tools_args import add_arguments
from auv_msgs_util.errors import UserError
from auv_msgs_util.rosbag2_mcap import BagError, read_bag_info, repair_bag

__all__ = ['BagToolError', 'add_arguments', 'run']


class BagToolError(UserError):
    """Bad bag input (one-line message, exit 2)."""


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


_ACTIONS = {'info': _info, 'repair': _repair}


def run(args: argparse.Namespace) -> int:
    """``auv-servo bag ...``."""
    try:
        return _ACTIONS[args.bag_command](args)
    except BagError as exc:
        raise BagToolError(str(exc).splitlines()[0] if str(exc) else 'bad bag') from None
