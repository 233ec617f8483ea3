"""Plain text of a reStructuredText docstring for ``--help`` (pure, no rclpy import).

The node modules' docstrings are their ``--help`` text and are written in reST for the API
docs; a terminal shows the markup raw. :func:`plain_text` drops it: ``literal`` -> literal,
:role:`~pkg.mod.name` -> name, :role:`pkg.mod` -> pkg.mod, `text <url>`_ -> text (url),
`default role` -> default role, and ``::`` that opens a literal block -> ``:``.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r':[a-z]+(?::[a-z]+)?:`(~?)([^`<]+?)(?:\s*<([^>]+)>)?`')
_LINK = re.compile(r'`([^`<]+?)\s*<([^>]+)>`_{1,2}')
_LITERAL = re.compile(r'``(.+?)``', re.S)
_DEFAULT = re.compile(r'(?<![`\w])`([^`]+)`(?![`\w])')


def _role(m: re.Match[str]) -> str:
    tilde, target, explicit = m.group(1), m.group(2).strip(), m.group(3)
    if explicit is not None:          # :role:`title <target>`: the title
        return target
    return target.rsplit('.', 1)[-1] if tilde else target


def plain_text(text: str) -> str:
    """``text`` with its inline reST markup removed (see the module docstring)."""
    text = _ROLE.sub(_role, text)
    text = _LINK.sub(lambda m: f'{m.group(1)} ({m.group(2)})', text)
    text = _LITERAL.sub(lambda m: m.group(1), text)
    text = _DEFAULT.sub(lambda m: m.group(1), text)
    return re.sub(r'(\S)::$', r'\1:', text, flags=re.M)


__all__ = ['plain_text']
