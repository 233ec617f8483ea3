"""The parameter tables of docs/nodes.md, generated from the nodes' :class:`ParamSpec` declarations.

``python tools/param_docs.py docs/nodes.md`` (``make param-docs``) rewrites the block between
:data:`BEGIN` and :data:`END`; ``--check`` only compares and exits 1 when the page has drifted
(``tests/test_param_docs.py`` and the site build, ``make docs``, fail on a drift too).
Each row is one declared parameter: type, code default, the value in the shipped
``config/<node>.yaml``, range / choices / read-only, and the declared description (with units).
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import yaml

__all__ = ['BEGIN', 'END', 'NODES', 'PAGE', 'parameter_tables', 'replace_block', 'main']

#: The page the tables live in (relative to the repository).
PAGE = Path('docs/nodes.md')
#: (node name, module holding its ``PARAMS``), in page order.
NODES: tuple[tuple[str, str], ...] = (
    ('sliding_mode_controller', 'auv_sonar_servo.sliding_mode_controller_node'),
    ('range_estimator', 'auv_sonar_servo.range_estimator_node'),
    ('plant_sim', 'auv_plant_sim.plant.node'),
)
BEGIN = ('<!-- BEGIN parameter tables: generated from the nodes\' PARAMS by '
         '`make param-docs`; do not edit -->')
END = '<!-- END parameter tables -->'

def _value(v: Any) -> str:
    if v is None:
        return ''
    if isinstance(v, bool):
        return f'`{str(v).lower()}`'
    if isinstance(v, float):
        return f'{v:g}'
    if isinstance(v, (list, tuple)):
        return '`[' + ', '.join(_value(x).strip('`') for x in v) + ']`'
    if isinstance(v, str):
        return f"`'{v}'`"
    return str(v)


def _bound(v: float) -> str:
    if isinstance(v, int):
        return str(v)
    return ('inf' if v > 0 else '-inf') if math.isinf(v) else f'{v:g}'


def _constraints(spec: Any) -> str:
    return ', '.join(spec.constraints(_bound))


def _shipped(node: str, config: Path) -> dict[str, Any]:
    path = config / f'{node}.yaml'
    if not path.is_file():
        return {}
    doc = yaml.safe_load(path.read_text(encoding='utf-8')) or {}
    from auv_msgs_util.namespaces import node_section
    return dict(node_section(doc, node) or {})


def parameter_tables(config: Path | None = None) -> str:
    """The generated Markdown: one table per node, between :data:`BEGIN` and :data:`END`.

    Parameters
    ----------
    config : Path, optional
        Directory of the shipped ``<node>.yaml`` files (default: the package's ``config/``).
    """
    if config is None:
        from auv_plant_sim.scenario.files import config_dir
        config = config_dir()
    out = [BEGIN]
    for node, module in NODES:
        specs = importlib.import_module(module).PARAMS
        shipped = _shipped(node, config)
        out += ['', f'`{node}` (shipped YAML: `config/{node}.yaml`)', '',
                '| parameter | type | default | shipped YAML | range | meaning |',
                '|---|---|---|---|---|---|']
        for spec in specs:
            out.append('| ' + ' | '.join((
                f'`{spec.name}`', spec.type_name, _value(spec.default),
                _value(shipped.get(spec.name)), _constraints(spec),
                spec.description.replace('|', '\\|'))) + ' |')
        others = sorted(k for k in shipped if k not in {s.name for s in specs})
        if others:
            out += ['', 'Also in the shipped YAML (ROS node parameters): '
                    + ', '.join(f'`{k}: {_value(shipped[k]).strip("`")}`' for k in others)
                    + '.']
    from auv_msgs_util.ros_params import COMMON_PARAMS
    out += ['', '`every node` (declared by `auv_msgs_util.ros_params.declare_parameters`)', '',
            '| parameter | type | default | range | meaning |', '|---|---|---|---|---|']
    for spec in COMMON_PARAMS:
        out.append('| ' + ' | '.join((
            f'`{spec.name}`', spec.type_name, _value(spec.default), _constraints(spec),
            spec.description.replace('|', '\\|'))) + ' |')
    out += ['', END]
    return '\n'.join(out)


def replace_block(text: str, block: str) -> str:
    """``text`` with the part from :data:`BEGIN` to :data:`END` replaced by ``block``."""
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise ValueError(f'the page must hold the markers {BEGIN!r} and {END!r} once each')
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    return head + block + tail


def main(argv: Sequence[str] | None = None) -> int:
    """``python tools/param_docs.py [--check] [docs/nodes.md]``."""
    p = argparse.ArgumentParser(prog='tools/param_docs.py',
                                description=__doc__.splitlines()[0])
    p.add_argument('readme', nargs='?', default=PAGE, type=Path, metavar='PAGE')
    p.add_argument('--check', action='store_true',
                   help='only compare; exit 1 if the page\'s block differs')
    args = p.parse_args(argv)
    try:
        text = args.readme.read_text(encoding='utf-8')
        new = replace_block(text, parameter_tables())
    except (OSError, ValueError) as exc:
        print(f'{p.prog}: error: {args.readme}: {exc}', file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f'{args.readme}: the parameter tables differ from the declarations; '
                  'run `make param-docs`', file=sys.stderr)
            return 1
        return 0
    if new != text:
        args.readme.write_text(new, encoding='utf-8')
    print(f'{args.readme}: parameter tables ' + ('updated' if new != text else 'up to date'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
