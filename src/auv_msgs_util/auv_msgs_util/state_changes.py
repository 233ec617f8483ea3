"""Report each state change once (pure, no rclpy): the rule behind every node's log lines.

A node evaluates its conditions every cycle (``failsafe``, ``saturated``, ``stale``, ...) and
hands them to a :class:`StateChanges`; only a change is returned, so the node logs it once
and never once per cycle. Values (a setpoint) are tracked the same way with
:meth:`StateChanges.value_changed`.
"""

from __future__ import annotations

from typing import Any, Hashable

ENTERED = 'entered'
LEFT = 'left'


class StateChanges:
    """Edge detector over named boolean conditions and tracked values.

    Every condition starts inactive and every value unknown; :meth:`reset` returns to that
    (a lifecycle cleanup).
    """

    def __init__(self) -> None:
        self._active: dict[Hashable, bool] = {}
        self._values: dict[Hashable, Any] = {}

    def update(self, name: Hashable, active: bool) -> str | None:
        """Record whether condition ``name`` holds now.

        Returns
        -------
        str or None
            ``ENTERED`` when it became true, ``LEFT`` when it became false, else None.
        """
        active = bool(active)
        if self._active.get(name, False) == active:
            return None
        self._active[name] = active
        return ENTERED if active else LEFT

    def active(self, name: Hashable) -> bool:
        """Whether condition ``name`` held at its last :meth:`update`."""
        return self._active.get(name, False)

    def value_changed(self, name: Hashable, value: Any) -> tuple[Any, Any] | None:
        """Record value ``name``; return ``(old, new)`` when it differs from the last one
        (``old`` is None for the first value), else None."""
        if name in self._values and self._values[name] == value:
            return None
        old = self._values.get(name)
        self._values[name] = value
        return old, value

    def reset(self) -> None:
        """Forget every condition and value."""
        self._active.clear()
        self._values.clear()
