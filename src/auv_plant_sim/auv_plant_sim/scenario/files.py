"""Where the shipped parameter and scenario YAML files are (``config/``, ``config/scenarios``).

Standard library only, so ``auv-servo --help`` can list the shipped scenarios without importing
the simulation.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ['available_scenarios', 'config_dir', 'config_search_path']


def config_search_path(module_file: str | Path | None = None,
                       prefixes: str | None = None) -> list[Path]:
    """Where the shipped parameter and scenario YAML files are looked for, in order.

    1. the package's own share directory next to the imported module (a colcon or pip install:
       ``<prefix>/lib/pythonX.Y/site-packages/auv_plant_sim`` -> ``<prefix>/share/
       auv_plant_sim/config``), so the code and the YAML of one install go together;
    2. the source tree of an editable install (``<repo>/config``);
    3. ``share/auv_plant_sim/config`` of every prefix on ``AMENT_PREFIX_PATH`` (the ament
       index), in order.

    Parameters
    ----------
    module_file : path, optional
        This module's file (default ``__file__``).
    prefixes : str, optional
        An ``os.pathsep``-separated prefix list (default ``$AMENT_PREFIX_PATH``).
    """
    here = Path(module_file or __file__).resolve()
    # the package directory: the innermost parent named auv_plant_sim (this module sits in a
    # subpackage of it)
    package = next((p for p in here.parents if p.name == 'auv_plant_sim'), here.parent)
    share = Path('share') / 'auv_plant_sim' / 'config'
    candidates = []
    if package.parent.name in ('site-packages', 'dist-packages') and len(package.parents) > 3:
        candidates.append(package.parents[3] / share)
    candidates += [package.parents[2] / 'config', package.parent / 'config']
    env = os.environ.get('AMENT_PREFIX_PATH', '') if prefixes is None else prefixes
    candidates += [Path(p) / share for p in env.split(os.pathsep) if p]
    return list(dict.fromkeys(candidates))


def config_dir() -> Path:
    """The directory holding the shipped parameter and scenario YAML files: the first entry of
    :func:`config_search_path` that has a ``scenarios`` folder (else the first entry)."""
    path = config_search_path()
    return next((c for c in path if (c / 'scenarios').is_dir()), path[0])


def available_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``config/scenarios``."""
    return sorted(p.stem for p in (config_dir() / 'scenarios').glob('*.yaml'))
