"""Sphinx extension: the generated pages of the documentation site.

On ``config-inited`` (before Sphinx looks for sources) it writes into ``docs/_generated/``:

* ``cli.md``: every ``auv-servo`` command's ``--help``, from :func:`auv_plant_sim.cli.build_parser`
  (the parser the command itself uses, at a fixed width of :data:`HELP_COLUMNS`), and the
  ``--help`` of every other executable the packages install (:data:`EXECUTABLES`, run as
  users run them);
* ``scenarios.md``: the shipped ``config/scenarios/*.yaml`` with their ``description`` fields;
* ``benchmarks.md``: the results JSON that ``make bench`` writes (``out/bench/results.json``, or
  the file named by ``$AUV_BENCH_JSON``), or how to produce it when there is none;
* ``node_graph.png``: the nodes and topics of one vehicle's graph (matplotlib).

It also warns (an error under ``sphinx-build -W``) when the parameter tables of ``docs/nodes.md``
differ from the nodes' declarations (``tools/param_docs.py``, ``make param-docs``).
Each function is usable without Sphinx (``tests/test_docs_site.py`` calls them).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Iterator

import yaml

DOCS = Path(__file__).resolve().parents[1]
REPO = DOCS.parent
GENERATED = DOCS / '_generated'
#: Terminal width the CLI page's help texts are formatted at (``COLUMNS``).
HELP_COLUMNS = 100
#: Where ``make bench`` (``benchmarks/run_all.py``) writes its results.
BENCH_JSON = REPO / 'out' / 'bench' / 'results.json'

#: The other console scripts of the three packages (their setup.py ``console_scripts``), whose
#: ``--help`` the CLI page shows as they print it.
EXECUTABLES = ('plant_sim', 'range_estimator', 'sliding_mode_controller', 'record', 'play',
               'foxglove_bridge')

#: One vehicle's graph: (publisher, topic, subscriber); '' for the outside world.
EDGES: tuple[tuple[str, str, str], ...] = (
    ('plant_sim', '/sonar/range', 'range_estimator'),
    ('range_estimator', '/range_estimate', 'sliding_mode_controller'),
    ('range_estimator', 'range_estimator/return_status', 'sliding_mode_controller'),
    ('sliding_mode_controller', '/thruster/command', 'plant_sim'),
    ('', '/setpoint', 'sliding_mode_controller'),
)


def _load_tool(name: str) -> Any:
    spec = importlib.util.spec_from_file_location(f'_docs_{name}', REPO / 'tools' / f'{name}.py')
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def _columns(n: int) -> Iterator[None]:
    old = os.environ.get('COLUMNS')
    os.environ['COLUMNS'] = str(n)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop('COLUMNS', None)
        else:
            os.environ['COLUMNS'] = old


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def help_texts() -> list[tuple[str, str]]:
    """``(command line, --help text)`` of ``auv-servo`` and every sub-command, depth first."""
    from auv_plant_sim.cli import build_parser

    out: list[tuple[str, str]] = []

    def walk(words: list[str], parser: argparse.ArgumentParser) -> None:
        out.append((' '.join(words), parser.format_help()))
        for name, sub in _subparsers(parser).items():
            walk([*words, name], sub)

    with _columns(HELP_COLUMNS):
        walk(['auv-servo'], build_parser())
    return out


def executable_help(name: str) -> str:
    """``NAME --help`` as the installed console script prints it (``COLUMNS`` =
    :data:`HELP_COLUMNS`); raises if it is missing or the help fails."""
    exe = Path(sys.executable).parent / name
    if not exe.is_file():
        raise FileNotFoundError(f'{exe}: the executable {name!r} is not installed')
    env = {**os.environ, 'COLUMNS': str(HELP_COLUMNS)}
    proc = subprocess.run([str(exe), '--help'], capture_output=True, text=True, env=env,
                          timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f'{name} --help exited {proc.returncode}: {proc.stderr[-500:]}')
    return proc.stdout


def cli_page() -> str:
    """The CLI reference (Markdown): one section per command with its ``--help``."""
    lines = ['# CLI reference', '',
             'Generated from the parsers the commands use (`auv_plant_sim.cli.build_parser()`) '
             f'at a width of {HELP_COLUMNS} columns: `COLUMNS={HELP_COLUMNS} '
             'auv-servo COMMAND --help` prints the same text. Exit statuses: '
             '{ref}`exit-statuses`.', '']
    for words, text in help_texts():
        lines += [f'## `{words}`', '', '```text', text.rstrip('\n'), '```', '']
    lines += ['# Node and tool executables', '',
              'The `--help` of the other executables, as they print it (a node passes everything '
              'after `--ros-args` to ROS).', '']
    for name in EXECUTABLES:
        lines += [f'## `{name}`', '', '```text', executable_help(name).rstrip('\n'), '```', '']
    return '\n'.join(lines)


def scenarios() -> list[dict[str, Any]]:
    """Name, file, description and duration of every shipped scenario, sorted by name."""
    rows = []
    for path in sorted((REPO / 'config' / 'scenarios').glob('*.yaml')):
        doc = yaml.safe_load(path.read_text(encoding='utf-8')) or {}
        sc = doc.get('scenario') or {}
        rows.append(dict(name=str(sc.get('name', path.stem)), file=path.name,
                         description=str(sc.get('description', '') or ''),
                         duration_s=sc.get('duration_s')))
    return sorted(rows, key=lambda r: r['name'])


def scenarios_page() -> str:
    """The scenarios page (Markdown table)."""
    lines = ['# Scenarios', '',
             'The shipped scenarios (`config/scenarios/*.yaml`, installed with `auv_plant_sim`), '
             'each run with `auv-servo run --scenario NAME` (or `--scenario FILE.yaml` for a file '
             'of your own); any field can be overridden with `--set SECTION.FIELD=VALUE`. '
             'Generated from the files\' `description` fields.', '',
             '| scenario | duration | description | file |', '|---|---|---|---|']
    for r in scenarios():
        dur = '' if r['duration_s'] is None else f"{float(r['duration_s']):g} s"
        desc = r['description'].replace('|', '\\|')
        lines.append(f"| `{r['name']}` | {dur} | {desc} | `config/scenarios/{r['file']}` |")
    lines += ['', 'The fault scenarios and what the system does under each: '
              '{doc}`/failure_behaviour`.', '']
    return '\n'.join(lines)


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f'{v:.4g}'
    if isinstance(v, (dict, list)):
        text = json.dumps(v, separators=(', ', ': '))
        return text if len(text) <= 120 else text[:117] + '...'
    return str(v).replace('|', '\\|').replace('\n', ' ')


def benchmarks_page(path: Path | None = None) -> str:
    """The benchmarks page: the figures of ``path`` (default :func:`bench_json`), never typed."""
    path = bench_json() if path is None else path
    lines = ['# Benchmarks', '',
             '`make bench` (= `.venv/bin/python benchmarks/run_all.py [--quick]`) runs every '
             '`benchmarks/bench_*.py` and writes `out/bench/results.json`. This page is generated '
             'from that file when the site is built (`make docs`; another file: '
             '`AUV_BENCH_JSON=FILE make docs`). Every ratio in it is measured side by side in '
             'one run; absolute figures depend on the machine and its load.', '',
             '| script | what it measures |', '|---|---|']
    for script in sorted((REPO / 'benchmarks').glob('bench_*.py')):
        first = (_docstring_line(script) or '').replace('|', '\\|')
        lines.append(f'| `benchmarks/{script.name}` | {first} |')
    lines.append('')
    if not path.is_file():
        lines += ['## Results', '',
                  f'No results file was present when this site was built (`{_rel(path)}`). '
                  'Produce one with `make bench` (about 20 minutes; `--quick` for a short run) '
                  'and build the site again.', '']
        return '\n'.join(lines)
    doc = json.loads(path.read_text(encoding='utf-8'))
    lines += ['## Results', '',
              f"From `{_rel(path)}`: `{doc.get('command', '')}`, Python "
              f"{doc.get('python', '?')} on {doc.get('machine', '?')}"
              + (', quick mode' if doc.get('quick') else '') + '.', '']
    for name, entry in sorted((doc.get('benchmarks') or {}).items()):
        lines += [f'### `{name}`', '']
        if 'error' in entry:
            lines += [f"Failed: `{_cell(entry['error'])}`", '']
            continue
        result = entry.get('result')
        if isinstance(result, dict) and isinstance(result.get('table'), str):
            lines += ['```text', result['table'].rstrip('\n'), '```', '']
        elif isinstance(result, dict):
            lines += ['| figure | value |', '|---|---|']
            lines += [f'| `{k}` | {_cell(v)} |' for k, v in result.items()]
            lines.append('')
        else:
            lines += [f'`{_cell(result)}`', '']
    return '\n'.join(lines)


def bench_json() -> Path:
    """The benchmark results the page renders: ``$AUV_BENCH_JSON`` or :data:`BENCH_JSON`."""
    env = os.environ.get('AUV_BENCH_JSON')
    return Path(env) if env else BENCH_JSON


def _rel(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def _docstring_line(path: Path) -> str:
    import ast
    doc = ast.get_docstring(ast.parse(path.read_text(encoding='utf-8'))) or ''
    return ' '.join(doc.split('\n\n')[0].split())


def node_graph_png(path: Path) -> None:
    """Draw one vehicle's node graph (:data:`EDGES`) into ``path`` (PNG)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyBboxPatch

    pos = {'plant_sim': (0.12, 0.5), 'range_estimator': (0.5, 0.82),
           'sliding_mode_controller': (0.88, 0.5), '': (0.88, 0.1)}
    label = {'plant_sim': 'plant_sim\n(auv_plant_sim)',
             'range_estimator': 'range_estimator\n(auv_sonar_servo)',
             'sliding_mode_controller': 'sliding_mode_controller\n(auv_sonar_servo)',
             '': 'user / scenario events'}
    fig, ax = plt.subplots(figsize=(9, 4.2), dpi=110)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.axis('off')
    for name, (x, y) in pos.items():
        w, h = 0.22, 0.13
        ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle='round,pad=0.01',
                                    fc='#e8f0fe' if name else '#f1f3f4', ec='#1a73e8'))
        ax.text(x, y, label[name], ha='center', va='center', fontsize=9)
    # (start, end, label position, label alignment) of each edge, at the boxes' borders
    route = {
        '/sonar/range': ((0.2, 0.57), (0.39, 0.82), (0.26, 0.72), 'right'),
        '/range_estimate': ((0.61, 0.84), (0.86, 0.57), (0.76, 0.76), 'left'),
        'range_estimator/return_status': ((0.56, 0.755), (0.77, 0.54), (0.64, 0.6), 'right'),
        '/thruster/command': ((0.77, 0.47), (0.23, 0.47), (0.5, 0.42), 'center'),
        '/setpoint': ((0.88, 0.165), (0.88, 0.435), (0.895, 0.3), 'left'),
    }
    for src, topic, dst in EDGES:
        start, end, (lx, ly), align = route[topic]
        ax.annotate('', xy=end, xytext=start,
                    arrowprops=dict(arrowstyle='-|>', color='#444', shrinkA=0, shrinkB=0))
        ax.text(lx, ly, topic, ha=align, va='center', fontsize=8, family='monospace',
                color='#0b5394')
    ax.text(0.12, 0.2, 'also from plant_sim: /clock (sim time),\n/truth/odom, /thruster/thrust',
            ha='center', fontsize=8, family='monospace', color='#555')
    ax.text(0.5, 0.02, 'every node: /diagnostics, /rosout; record and foxglove_bridge take any '
            'topic', ha='center', fontsize=8, color='#555')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def parameter_drift() -> str | None:
    """Why ``docs/nodes.md``'s parameter tables differ from the declarations, or None."""
    param_docs = _load_tool('param_docs')
    page = DOCS / 'nodes.md'
    text = page.read_text(encoding='utf-8')
    try:
        new = param_docs.replace_block(text, param_docs.parameter_tables())
    except ValueError as exc:
        return f'{page}: {exc}'
    if new != text:
        return (f'{page}: the parameter tables differ from the nodes\' declarations; '
                'run `make param-docs`')
    return None


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.is_file() or path.read_text(encoding='utf-8') != text:
        path.write_text(text, encoding='utf-8')


def generate(out: Path = GENERATED) -> None:
    """Write every generated page and picture into ``out``."""
    _write(out / 'cli.md', cli_page())
    _write(out / 'scenarios.md', scenarios_page())
    _write(out / 'benchmarks.md', benchmarks_page())
    node_graph_png(out / 'node_graph.png')


def _on_config_inited(app: Any, config: Any) -> None:
    from sphinx.util import logging
    generate()
    drift = parameter_drift()
    if drift:
        logging.getLogger(__name__).warning(drift)


def setup(app: Any) -> dict[str, Any]:
    app.connect('config-inited', _on_config_inited)
    return {'parallel_read_safe': True, 'parallel_write_safe': True}
