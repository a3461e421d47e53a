"""The loop's end of the command mailbox: take at most one command between two ticks.

:class:`LoopCommands` is built before the loop starts with one handler per
operation and per loop parameter (:data:`hilrt.rt.live.params.LOOP_TARGETS`);
:meth:`LoopCommands.service` is called once per tick, after the tick's hand-off.
With no command waiting it is one comparison of two shared-memory words; with
one, it calls the handler, which returns the value applied (a float) or raises
:class:`RefusedError` with a reason code, and acks it. Nothing in it waits, and a
client that floods fills the bounded mailbox, not the loop.

:class:`OutputScale` is the ramped controller output factor: a set moves the
target; each tick the applied factor moves towards it by at most ``rate_per_s``
times the period, so a jump 0 -> 1 takes 1 s at the default rate.
"""

from __future__ import annotations

from collections.abc import Callable

from hilrt.rt.live import mailbox as mb

Handler = Callable[[float, str, int], float]
"""(value, text, client) -> value applied; raise LoopRefusedError to refuse."""


class LoopRefusedError(Exception):
    """A handler's refusal; ``reason`` is a mailbox REASON_* code."""

    def __init__(self, reason: int) -> None:
        super().__init__(mb.REASON_TEXT.get(reason, str(reason)))
        self.reason = reason


class LoopCommands:
    """Dispatches mailbox requests to the loop's handlers (loop process, between ticks)."""

    def __init__(
        self,
        mailbox: mb.Mailbox,
        ops: dict[int, Handler],
        setters: dict[int, Handler],
    ) -> None:
        self.mailbox = mailbox
        self._ops = ops
        self._setters = setters
        self._poll = mailbox.poll
        self._req = mailbox.requests
        self.taken = 0
        self.tick = 0
        """The index of the next tick while a handler runs (for the supervisor's records)."""

    def service(self, tick: int = 0) -> bool:
        """Apply and ack at most one waiting command before tick ``tick``; True when one
        was taken."""
        slot = self._poll()
        if slot < 0:
            return False
        self.tick = tick
        r = self._req[slot]
        op = int(r["op"])
        value = float(r["value"])
        client = int(r["client"])
        text = r["text"].decode(errors="replace") if op == mb.OP_RELOAD else ""
        handler = self._setters.get(int(r["target"])) if op == mb.OP_SET else self._ops.get(op)
        status, reason, applied = mb.ACK_APPLIED, mb.REASON_NONE, value
        if handler is None:
            status = mb.ACK_REFUSED
            reason = mb.REASON_UNKNOWN_TARGET if op == mb.OP_SET else mb.REASON_NOT_SUPPORTED
        else:
            try:
                applied = float(handler(value, text, client))
            except LoopRefusedError as exc:
                status, reason = mb.ACK_REFUSED, exc.reason
            except Exception:  # a handler bug must not stop the loop: refuse and go on
                status, reason = mb.ACK_REFUSED, mb.REASON_FAILED
        self.mailbox.ack(slot, status, reason, applied)
        self.taken += 1
        return True


class OutputScale:
    """Ramped factor 0..1 on the controller output (loop process)."""

    def __init__(self, period_s: float, rate_per_s: float = 1.0, initial: float = 1.0) -> None:
        if not period_s > 0 or not rate_per_s > 0:
            raise ValueError("period_s and rate_per_s must be > 0")
        self.step_max = rate_per_s * period_s
        self.value = float(initial)
        self.target = float(initial)

    def set(self, target: float, _text: str = "", _client: int = 0) -> float:
        """New target (0..1, else LoopRefusedError); returns it (the value the ramp goes to)."""
        if not 0.0 <= target <= 1.0:
            raise LoopRefusedError(mb.REASON_OUT_OF_BOUNDS)
        self.target = target
        return target

    def step(self) -> float:
        """One tick of the ramp; the factor to apply this tick."""
        d = self.target - self.value
        if d > self.step_max:
            self.value += self.step_max
        elif d < -self.step_max:
            self.value -= self.step_max
        else:
            self.value = self.target
        return self.value
