"""The structure the docs describe: no import cycle anywhere in src/, modules of one concern of
at most MAX_LINES lines, and the simulation package in its subpackages."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
MAX_LINES = 600
SUBPACKAGES = {'scenario', 'plant', 'sim', 'metrics', 'graph', 'sweep', 'paper', 'analysis'}


def modules() -> dict[str, Path]:
    out = {}
    for path in SRC.glob('*/*/**/*.py'):
        parts = path.relative_to(SRC).parts[1:]
        out['.'.join(parts)[:-3].removesuffix('.__init__')] = path
    return out


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (function-level imports included)."""
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                if node.module in mods:
                    edges[name].add(node.module)
                edges[name] |= {f'{node.module}.{a.name}' for a in node.names
                                if f'{node.module}.{a.name}' in mods}
            elif isinstance(node, ast.Import):
                edges[name] |= {a.name for a in node.names if a.name in mods}
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return found


@pytest.mark.pure
def test_the_cycle_finder_finds_a_cycle_and_passes_a_chain():
    assert cycles({'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}) == [['a', 'b', 'c']]
    assert cycles({'a': {'b'}, 'b': {'c'}, 'c': set()}) == []


@pytest.mark.pure
def test_no_import_cycle_anywhere_in_src():
    mods = modules()
    assert 'auv_plant_sim.sim.engine' in mods and 'auv_sonar_servo.sliding_mode' in mods
    assert cycles(import_graph(mods)) == []


@pytest.mark.pure
def test_modules_stay_within_the_line_budget():
    long = {name: n for name, path in modules().items()
            if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert not long, long


@pytest.mark.pure
def test_the_simulation_package_is_its_subpackages():
    pkg = SRC / 'auv_plant_sim' / 'auv_plant_sim'
    subpackages = {p.parent.name for p in pkg.glob('*/__init__.py')}
    assert SUBPACKAGES <= subpackages
    flat = sorted(p.name for p in pkg.glob('*.py'))
    assert flat == ['__init__.py', 'cli.py', 'entry.py'], flat
