"""Each package's package.xml declares what its sources import (rosdep reads exec_depend) and
requirements/runtime.txt pins it (pip reads that): an import added without both fails here."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('auv_msgs_util', 'auv_plant_sim', 'auv_sonar_servo')

# third-party top-level module -> (rosdep key, PyPI distribution pinned in requirements/runtime.txt)
PYTHON_DEPS = {
    'numpy': ('python3-numpy', 'numpy'),
    'yaml': ('python3-yaml', 'PyYAML'),
    'scipy': ('python3-scipy', 'scipy'),
    'matplotlib': ('python3-matplotlib', 'matplotlib'),
    'tqdm': ('python3-tqdm', 'tqdm'),
    'numba': ('python3-numba', 'numba'),
    'zstandard': ('python3-zstandard', 'zstandard'),
    'lz4': ('python3-lz4', 'lz4'),
    'mcap': ('python3-mcap-pip', 'mcap'),
    'foxglove': ('python3-foxglove-sdk-pip', 'foxglove-sdk'),
    'dask': ('python3-dask', 'dask'),
    'distributed': ('python3-distributed', 'distributed'),
    'pyarrow': ('python3-pyarrow-pip', 'pyarrow'),
    'optuna': ('python3-optuna-pip', 'optuna'),
    'cmaes': ('python3-cmaes-pip', 'cmaes'),
}
# ROS packages (from the ros-jazzy wheels of requirements/runtime.txt): the module is the key
ROS_PACKAGES = frozenset({
    'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'rosgraph_msgs', 'std_msgs', 'sensor_msgs',
    'nav_msgs', 'geometry_msgs', 'diagnostic_msgs', 'lifecycle_msgs', *PACKAGES})


def third_party_imports(pkg_dir: Path, own: str) -> dict[str, str]:
    """Top-level modules imported anywhere in ``pkg_dir`` (function-level imports too) that are
    neither the standard library nor ``own``, each with the first file importing it (relative
    to ``pkg_dir``)."""
    found: dict[str, str] = {}
    for path in sorted(pkg_dir.rglob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top != own and top not in sys.stdlib_module_names:
                    found.setdefault(top, path.relative_to(pkg_dir).as_posix())
    return found


def depends(package_xml: Path, tag: str = 'exec_depend') -> set[str]:
    """The ``<tag>`` entries of a package.xml."""
    return {(e.text or '').strip() for e in ET.parse(package_xml).getroot().iter(tag)}


def rosdep_key(module: str) -> str | None:
    """The rosdep key ``module`` is declared under, None for a module this test does not know."""
    if module in PYTHON_DEPS:
        return PYTHON_DEPS[module][0]
    return module if module in ROS_PACKAGES else None


def undeclared(pkg_dir: Path, own: str, package_xml: Path) -> dict[str, str]:
    """Imported module -> importing file, for every import without a matching exec_depend."""
    declared = depends(package_xml)
    return {m: f for m, f in third_party_imports(pkg_dir, own).items()
            if rosdep_key(m) not in declared}


def pinned(requirements: Path) -> set[str]:
    """Distribution names pinned in a requirements file (extras dropped, case folded)."""
    names = set()
    for line in requirements.read_text().splitlines():
        m = re.match(r'\s*([A-Za-z0-9_.-]+)(\[[^]]*\])?\s*==', line)
        if m:
            names.add(m.group(1).lower())
    return names


@pytest.mark.parametrize('pkg', PACKAGES)
def test_every_import_is_an_exec_depend(pkg):
    missing = undeclared(ROOT / 'src' / pkg / pkg, pkg, ROOT / 'src' / pkg / 'package.xml')
    assert not missing, (
        f'src/{pkg}/package.xml: no <exec_depend> for '
        + ', '.join(f'{m} (imported by {f}; key {rosdep_key(m) or "? add it to PYTHON_DEPS"})'
                    for m, f in sorted(missing.items())))


@pytest.mark.parametrize('pkg', PACKAGES)
def test_every_python_exec_depend_is_imported(pkg):
    """A python3-* exec_depend no source imports any more is stale."""
    used = {rosdep_key(m) for m in third_party_imports(ROOT / 'src' / pkg / pkg, pkg)}
    stale = {k for k in depends(ROOT / 'src' / pkg / 'package.xml')
             if k.startswith('python3-') and k not in used}
    assert not stale, f'src/{pkg}/package.xml: nothing imports {sorted(stale)}'


def test_every_imported_distribution_is_pinned_for_pip():
    imported = set().union(*(third_party_imports(ROOT / 'src' / p / p, p) for p in PACKAGES))
    runtime = pinned(ROOT / 'requirements' / 'runtime.txt')
    missing = sorted(PYTHON_DEPS[m][1] for m in imported & PYTHON_DEPS.keys()
                     if PYTHON_DEPS[m][1].lower() not in runtime)
    assert not missing, f'requirements/runtime.txt does not pin {missing}'


def test_each_dependency_is_pinned_once():
    names = [n for f in sorted((ROOT / 'requirements').glob('*.txt')) for n in sorted(pinned(f))]
    assert len(names) == len(set(names)), sorted({n for n in names if names.count(n) > 1})


def test_an_undeclared_import_is_found(tmp_path):
    """The scan sees a function-level import and an import from a sub-package, and ignores the
    standard library and the package itself."""
    src = tmp_path / 'pkg'
    (src / 'sub').mkdir(parents=True)
    (src / 'a.py').write_text('import os\nimport numpy as np\nfrom pkg import b\n')
    (src / 'sub' / 'c.py').write_text('def f():\n    import numba.core\n    from yaml import x\n')
    xml = tmp_path / 'package.xml'
    xml.write_text('<package format="3"><name>pkg</name>'
                   '<exec_depend>python3-numpy</exec_depend>'
                   '<test_depend>python3-numba</test_depend></package>')
    assert undeclared(src, 'pkg', xml) == {'numba': 'sub/c.py', 'yaml': 'sub/c.py'}
