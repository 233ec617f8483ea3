"""The generated evidence blocks of the docs pages, shared by the evidence tools
(``thruster_evidence.py``, ``latency_evidence.py``, ``quality_evidence.py``).

Each tool runs its ensembles into a summary dict, writes it as the page's JSON and renders
its figures into the page between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``
(:func:`rewrite_block`); :func:`main` is their common command line (run, ``--render``,
``--check``) and :func:`same_summary` the evidence tests' comparison of a fresh run with the
committed summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import math
from pathlib import Path
from typing import Any, Callable, Sequence


def markers(name: str) -> tuple[str, str]:
    """The begin and end markers of block ``name``."""
    return f'<!-- {name}:begin -->', f'<!-- {name}:end -->'


def rewrite_block(text: str, name: str, body: str) -> str:
    """``text`` with the block ``name`` (between its :func:`markers`) replaced by ``body``.

    Raises ``ValueError`` naming the marker when ``text`` does not hold the block once."""
    begin, end = markers(name)
    for marker in (begin, end):
        if text.count(marker) != 1:
            raise ValueError(f'{marker} must occur once in the page, found {text.count(marker)}')
    if text.index(end) < text.index(begin):
        raise ValueError(f'{end} comes before {begin}')
    head, rest = text.split(begin, 1)
    _old, tail = rest.split(end, 1)
    return f'{head}{begin}\n{body}\n{end}{tail}'


def pm(mean: float, sd: float) -> str:
    """``mean ± sd`` with the sd to two significant digits and the mean to the same place
    (three significant digits of the mean when the sd is 0 to 1e-9 relative)."""
    if not (math.isfinite(mean) and math.isfinite(sd)):
        return f'{mean:g} ± {sd:g}'
    if sd <= 1e-9 * abs(mean):            # the same in every seed, to rounding
        return f'{mean:.3g} ± 0'
    places = max(0, 1 - math.floor(math.log10(sd)))
    return f'{mean:.{places}f} ± {sd:.{places}f}'


def same_summary(a: Any, b: Any, rel: float = 1e-9) -> bool:
    """The same structure with numbers equal to ``rel`` relative (NaN equal to NaN)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(
            same_summary(a[k], b[k], rel) for k in a)
    if isinstance(a, (list, tuple)):
        return (isinstance(b, (list, tuple)) and len(a) == len(b)
                and all(same_summary(x, y, rel) for x, y in zip(a, b)))
    if isinstance(a, float) or isinstance(b, float):
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b)):
            return False
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b or abs(a - b) <= rel * max(abs(a), abs(b)) + 1e-12
    return bool(a == b)


def main(argv: Sequence[str] | None, *, doc: str, run: Callable[[], dict[str, Any]],
         rewrite: Callable[[str, dict[str, Any]], str], page: Path, summary: Path) -> int:
    """The evidence tools' command line: run the ensembles and write ``summary`` (default),
    then render ``page`` from ``summary``; ``--render`` only renders, ``--check`` exits 1 when
    the page differs from the rendering of the committed summary."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--render', action='store_true', help='re-render the page only')
    group.add_argument('--check', action='store_true', help='exit 1 if the page is stale')
    args = parser.parse_args(argv)
    if not (args.render or args.check):
        summary.write_text(json.dumps(run(), indent=1) + '\n', encoding='utf-8')
    committed = json.loads(summary.read_text(encoding='utf-8'))
    text = page.read_text(encoding='utf-8')
    new = rewrite(text, committed)
    if args.check:
        if new != text:
            print(f'{page} is stale against {summary}: render it with --render',
                  file=sys.stderr)
        return 0 if new == text else 1
    page.write_text(new, encoding='utf-8')
    return 0
