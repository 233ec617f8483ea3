"""Sphinx configuration of the documentation site (``make docs``).

MyST Markdown sources in ``docs/``; ``_ext/auv_docs.py`` writes the generated pages (CLI,
scenarios, benchmarks, node graph) into ``docs/_generated/`` before the sources are read.
"""

from __future__ import annotations

import importlib.util
import re
import sys
from typing import Any
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / '_ext'))

project = 'auv_sonar_servo'
author = 'auv_sonar_servo contributors'
copyright = 'auv_sonar_servo contributors, Apache-2.0'

extensions = [
    'myst_parser',
    'sphinx.ext.autodoc',
    'sphinx.ext.napoleon',
    'auv_docs',
]
source_suffix = {'.md': 'markdown', '.rst': 'restructuredtext'}
exclude_patterns = ['_build', '_ext', '_generated/*.md']   # included by cli.md, ...
myst_enable_extensions = ['colon_fence', 'dollarmath']
myst_heading_anchors = 3

html_theme = 'furo'
html_title = 'auv_sonar_servo'
html_static_path: list[str] = []

# numpy-style docstrings of the pure cores
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_ivar = True        # Attributes as a field list: no second entry beside the members
autodoc_member_order = 'bysource'
autodoc_typehints = 'description'
autodoc_default_options = {'members': True, 'show-inheritance': False}
# the API pages cover the pure cores, which never import rclpy; a machine without the ROS 2
# wheels still builds them
autodoc_mock_imports = [name for name in ('rclpy',) if importlib.util.find_spec(name) is None]


_SPANS = re.compile(r'(``.*?``|`[^`]*`)')


def _plain(segment: str) -> str:
    """Docstring text outside literals, as plain text: ``|x|`` is an absolute value, not a
    substitution, and ``word_`` a name (numpy's ``bool_``), not a hyperlink reference."""
    segment = re.sub(r'(?<!\\)\|', r'\\|', segment)
    return re.sub(r'(\w)_(?=\W|$)', r'\1\\_', segment)


def _docstring_as_text(app: Any, what: str, name: str, obj: Any, options: Any,
                       lines: list[str]) -> None:
    for i, line in enumerate(lines):
        if line.lstrip().startswith(('|', '+')):
            continue                            # a reST table row
        parts = _SPANS.split(line)
        lines[i] = ''.join(part if k % 2 else _plain(part) for k, part in enumerate(parts))


def setup(app: Any) -> None:
    app.connect('autodoc-process-docstring', _docstring_as_text)
