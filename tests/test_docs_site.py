"""The documentation site builds (warnings as errors) and holds every page, image and link.

Marker ``docs``: not in ``make test``; ``make docs-check`` (and .ci/run after ``make docs``) runs
it. The site is built once into a temporary folder; every generated HTML file is parsed and every
local ``href`` / ``src`` resolved (file, and the ``#fragment`` among the target's ids). Where
``/usr/bin/chromium`` exists the pages with figures are also opened headless and every image
must decode.
"""

from __future__ import annotations

import html
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / 'docs'
BIN = Path(sys.executable).parent
CHROMIUM = next((p for p in ('/usr/bin/chromium', shutil.which('chromium') or '')
                 if p and os.access(p, os.X_OK)), None)

pytestmark = pytest.mark.docs

#: Pages the site must have (docnames); the toctree of index.md lists them.
PAGES = ('index', 'getting_started', 'nodes', 'runs', 'cli', 'scenarios', 'paper_vs_ours',
         'beyond_the_paper', 'sweeps', 'failure_behaviour', 'benchmarks', 'architecture',
         'control_law', 'testing', 'api', 'thruster_models', 'sonar_quality', 'sonar_latency')


def _auv_docs():
    spec = importlib.util.spec_from_file_location('_auv_docs', DOCS / '_ext' / 'auv_docs.py')
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _Refs(HTMLParser):
    """Every ``href`` / ``src`` and every ``id`` (and ``name``) of one HTML file."""

    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str, str]] = []     # (tag, attribute, value)
        self.ids: set[str] = set()
        self.images: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if value is None:
                continue
            if name in ('href', 'src'):
                self.refs.append((tag, name, value))
            if name in ('id', 'name') and tag != 'meta':
                self.ids.add(value)
        if tag == 'img':
            self.images.append(dict(attrs).get('src') or '')


def _parse(path: Path) -> _Refs:
    parser = _Refs()
    parser.feed(path.read_text(encoding='utf-8'))
    return parser


def _local(value: str) -> bool:
    scheme = urlsplit(value).scheme
    return not scheme and not value.startswith('//')


@pytest.fixture(scope='module')
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp('html')
    proc = subprocess.run([sys.executable, '-m', 'sphinx', '-W', '--keep-going', '-q',
                           '-b', 'html', str(DOCS), str(out)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    return out


@pytest.mark.process
def test_every_page_is_built_and_listed(site):
    for page in PAGES:
        assert (site / f'{page}.html').is_file(), page
    index = _parse(site / 'index.html')
    linked = {urlsplit(v).path for _, a, v in index.refs if a == 'href' and _local(v)}
    assert {f'{p}.html' for p in PAGES if p != 'index'} <= linked


@pytest.mark.process
def test_every_local_link_and_image_resolves(site):
    pages = sorted(site.rglob('*.html'))
    parsed = {p: _parse(p) for p in pages}
    missing, images = [], 0
    for page, refs in parsed.items():
        for tag, attr, value in refs.refs:
            if not _local(value) or value.startswith(('mailto:', 'javascript:', 'data:')):
                continue
            url = urlsplit(value)
            target = (page.parent / unquote(url.path)).resolve() if url.path else page
            if not target.exists():
                missing.append(f'{page.relative_to(site)}: <{tag} {attr}="{value}">')
                continue
            if target.is_dir():
                target = target / 'index.html'
            if url.fragment and target.suffix == '.html' and target in parsed \
                    and unquote(url.fragment) not in parsed[target].ids:
                missing.append(f'{page.relative_to(site)}: #{url.fragment} not in '
                               f'{target.relative_to(site)}')
            if tag == 'img':
                images += 1
                data = target.read_bytes()
                assert data.startswith(b'\x89PNG') or b'<svg' in data[:500], target
    assert not missing, '\n'.join(missing)
    # the node graph, the paper's figures, the maps: at least the committed figures are shown
    assert images >= len(list((DOCS / 'figures').glob('*.png')))


def _pre_blocks(path: Path) -> list[str]:
    text = path.read_text(encoding='utf-8')
    return [html.unescape(re.sub(r'<[^>]+>', '', block))
            for block in re.findall(r'<pre>(.*?)</pre>', text, flags=re.S)]


@pytest.mark.process
@pytest.mark.parametrize('words', [[], ['run'], ['sweep'], ['bag', 'repair']])
def test_cli_page_is_the_commands_help(site, words):
    env = dict(os.environ, COLUMNS=str(_auv_docs().HELP_COLUMNS))
    proc = subprocess.run([str(BIN / 'auv-servo'), *words, '--help'], capture_output=True,
                          text=True, env=env, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip('\n') in [b.rstrip('\n') for b in _pre_blocks(site / 'cli.html')]


@pytest.mark.process
@pytest.mark.parametrize('name', ['plant_sim', 'range_estimator', 'sliding_mode_controller',
                                  'record', 'play', 'foxglove_bridge'])
def test_cli_page_holds_every_other_executables_help(site, name):
    assert name in _auv_docs().EXECUTABLES
    env = dict(os.environ, COLUMNS=str(_auv_docs().HELP_COLUMNS))
    proc = subprocess.run([str(BIN / name), '--help'], capture_output=True, text=True, env=env,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip('\n') in [b.rstrip('\n') for b in _pre_blocks(site / 'cli.html')]


@pytest.mark.process
def test_parameter_and_scenario_pages_hold_every_declaration(site):
    nodes = (site / 'nodes.html').read_text(encoding='utf-8')
    from auv_sonar_servo.sliding_mode_controller_node import PARAMS
    for spec in PARAMS:
        assert f'<code class="docutils literal notranslate"><span class="pre">{spec.name}' \
            in nodes, spec.name
    scenarios = (site / 'scenarios.html').read_text(encoding='utf-8')
    for path in (ROOT / 'config' / 'scenarios').glob('*.yaml'):
        assert path.stem in scenarios, path.name


@pytest.mark.pure
def test_benchmarks_page_renders_the_results_file_or_says_how_to_make_one(tmp_path):
    auv_docs = _auv_docs()
    absent = auv_docs.benchmarks_page(tmp_path / 'none.json')
    assert 'make bench' in absent and 'No results file' in absent
    results = tmp_path / 'results.json'
    results.write_text(json.dumps({
        'command': 'python benchmarks/run_all.py --quick', 'quick': True, 'python': '3.11.7',
        'machine': 'x86_64', 'benchmarks': {
            'bench_cores': {'elapsed_s': 1.0, 'result': {'table': 'steps/s  12345.6'}},
            'bench_graph': {'elapsed_s': 2.0, 'result': {'rtf_events': 98.765}},
            'bench_flush': {'error': 'RuntimeError: boom'}}}))
    page = auv_docs.benchmarks_page(results)
    assert 'steps/s  12345.6' in page and '| `rtf_events` | 98.77 |' in page
    assert 'Failed: `RuntimeError: boom`' in page and 'No results file' not in page


@pytest.mark.process
@pytest.mark.skipif(CHROMIUM is None, reason='no chromium on this machine')
def test_pages_with_figures_show_their_images_in_a_browser(site, tmp_path):
    pages = ['index.html'] + sorted(p.name for p in site.glob('*.html')
                                    if p.name != 'index.html' and _parse(p).images)
    assert len(pages) > 3
    for name in pages:
        page = site / name
        images = _parse(page).images
        # the page itself: the browser's DOM keeps every image
        dom = _dump_dom(page.as_uri(), tmp_path)
        assert len(re.findall(r'<img\b', dom)) >= len(images), name
        # a probe beside it loads each image: naturalWidth > 0 once decoded
        probe = page.parent / f'_probe_{page.stem}.html'
        probe.write_text('<!DOCTYPE html><html><body>' + ''.join(
            f'<img src="{html.escape(src)}" onload="this.dataset.w=this.naturalWidth" '
            'onerror="this.dataset.w=\'error\'">' for src in images) + '</body></html>')
        dom = _dump_dom(probe.as_uri(), tmp_path)
        widths = re.findall(r'data-w="([^"]*)"', dom)
        assert len(widths) == len(images), (name, dom[-500:])
        assert all(w.isdigit() and int(w) > 0 for w in widths), (name, widths)


def _dump_dom(url: str, tmp_path: Path) -> str:
    proc = subprocess.run(
        [str(CHROMIUM), '--headless', '--no-sandbox', '--disable-gpu',
         '--disable-background-networking', '--disable-component-update', '--disable-sync',
         '--no-first-run', f'--user-data-dir={tmp_path / "chromium"}',
         '--virtual-time-budget=5000', '--dump-dom', url],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout
