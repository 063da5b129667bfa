"""Pairing of several input streams by exact stamp, as the lockstep graph needs it."""
from __future__ import annotations

from typing import Any


class StampPairer:
    """Collects one message per input for each stamp and releases them together.

    Stamps at or before the last released one are old: offer() ignores them, and `is_old`
    lets a node answer a repeated request for the last stamp from its cache instead.
    """

    def __init__(self, n_inputs: int) -> None:
        self.pending: list[dict[int, Any]] = [{} for _ in range(n_inputs)]
        self.last_ns: int | None = None

    def is_old(self, t_ns: int) -> bool:
        return self.last_ns is not None and t_ns <= self.last_ns

    def offer(self, i: int, t_ns: int, msg: Any) -> list[Any] | None:
        """Store msg as input i for t_ns; once every input has t_ns, return their messages."""
        if self.is_old(t_ns):
            return None
        self.pending[i][t_ns] = msg
        if not all(t_ns in p for p in self.pending):
            return None
        return self.take(t_ns)

    def take(self, t_ns: int) -> list[Any]:
        """Release stamp t_ns now, complete or not (None for a missing input); older stamps are dropped."""
        msgs = [p.pop(t_ns, None) for p in self.pending]
        for p in self.pending:  # inputs older than this stamp will never be completed
            for old in [k for k in p if k < t_ns]:
                del p[old]
        self.last_ns = t_ns
        return msgs

    def oldest_incomplete(self) -> int | None:
        """The earliest stamp some input has arrived for, or None."""
        stamps = [k for p in self.pending for k in p]
        return min(stamps) if stamps else None
