"""Warnings of one kind at most once per period, saying how many were held back."""

from __future__ import annotations

from collections.abc import Callable


class WarnThrottle:
    """``warn(kind, text)`` passes ``text`` to ``emit`` at most once per ``period`` per kind
    (on ``clock``), with the number held back since the last one of that kind."""

    def __init__(self, emit: Callable[[str], object], period: float,
                 clock: Callable[[], float]) -> None:
        self.emit, self.period, self.clock = emit, float(period), clock
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def warn(self, kind: str, text: str) -> bool:
        """Whether ``text`` went out now (else it is counted as held back)."""
        now = self.clock()
        last = self._last.get(kind)
        if last is not None and 0.0 <= now - last < self.period:   # (a clock stepped
            # back never silences a kind: the next warning goes out)
            self._held[kind] = self._held.get(kind, 0) + 1
            return False
        self._last[kind] = now
        held = self._held.pop(kind, 0)
        self.emit(text + (f" ({held} more of this kind held back)" if held else ""))
        return True


__all__ = ["WarnThrottle"]
