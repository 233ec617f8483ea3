"""The one user-error type of the project.

Bad input -- a file, a parameter, a command-line argument, a scenario field -- raises
:class:`UserError` with one line naming what is wrong and what is allowed. ``auv-servo``
(``auv_plant_sim.cli``) and every node executable (``auv_msgs_util.node_main``) print that
line and exit with status 2; any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = ['UserError', 'one_line']


class UserError(ValueError):
    """Bad user input: reported as one line, exit status 2.

    A :class:`ValueError`, so callers that guard a validation with ``except ValueError``
    (the parameter services' refusals, the scenario event checks) keep working.
    """


def one_line(exc: BaseException) -> str:
    """The first line of ``exc``'s message (its type name if it has none)."""
    text = str(exc)
    return text.splitlines()[0] if text.strip() else type(exc).__name__
