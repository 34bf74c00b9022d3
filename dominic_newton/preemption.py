"""Stop signals: SIGTERM and SIGUSR1 end a training loop as Ctrl-C does, with a checkpoint and a one-line message.

Preemptible cloud machines, Kubernetes and SLURM send SIGTERM (SLURM's ``--signal`` SIGUSR1 ahead of a time limit)
and kill the process a grace period later (30 s by default on Kubernetes and SLURM). While ``stop_on_signals()`` is
active, either signal only requests a stop; the training loops (``Runner.learn``, ``Population.learn``) call
``check_stop()`` before each iteration, which then raises ``StopRequested``, a ``KeyboardInterrupt``: the loop's
Ctrl-C path saves a checkpoint and re-raises. The iteration in flight runs to its end first, so the checkpoint is
the one a periodic save would write there and a resumed run continues exactly (Ctrl-C lands anywhere and drops the
iteration in flight). ``exit_status`` is a shell's, 128 + the signal's number: 130 after Ctrl-C, 143 after SIGTERM,
138 after SIGUSR1.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = [
    "STOP_SIGNALS",
    "StopRequested",
    "check_stop",
    "exit_status",
    "interrupts_deferred",
    "stop_on_signals",
    "stop_reason",
]

STOP_SIGNALS = (signal.SIGTERM, signal.SIGUSR1)

_requested: list[int] = []  # the stop signals received while stop_on_signals is active, in order


class StopRequested(KeyboardInterrupt):
    """A stop signal, raised by ``check_stop`` between iterations (or at once, see ``stop_on_signals``)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def stop_on_signals(*, between_iterations: bool = True) -> Iterator[None]:
    """While active, SIGTERM and SIGUSR1 stop the training loop: ``StopRequested`` from its next ``check_stop()``, or
    (``between_iterations=False``) raised at once wherever the signal lands, as Ctrl-C's KeyboardInterrupt. The
    previous handlers come back on exit. Call it from the main thread (Python's signal handlers run there)."""

    def request(signum: int, frame) -> None:
        _requested.append(signum)

    def at_once(signum: int, frame) -> None:
        raise StopRequested(signum)

    handler = request if between_iterations else at_once
    _requested.clear()
    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
        _requested.clear()


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """A Ctrl-C (SIGINT) that lands in the block takes effect when the block ends: for the bookkeeping that must
    happen whole, an iteration's counters, metrics records and checkpoints (a population whose members were saved at
    different iterations would not resume). Outside the main thread, where Python runs no signal handlers, or under a
    handler set outside Python, the block runs as it is; an ignored SIGINT stays ignored."""
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or previous is None:
        yield
        return
    pending: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if not pending or previous is signal.SIG_IGN:
        return
    if callable(previous):
        previous(signal.SIGINT, None)  # Python's own handler raises KeyboardInterrupt
    else:  # SIG_DFL
        raise KeyboardInterrupt


def check_stop() -> None:
    """Raise ``StopRequested`` (the first signal's) when a stop signal came under ``stop_on_signals``."""
    if _requested:
        raise StopRequested(_requested[0])


def exit_status(interrupt: KeyboardInterrupt) -> int:
    """A shell's exit status after ``interrupt``: 128 + the signal's number (SIGINT for Ctrl-C)."""
    return 128 + (interrupt.signum if isinstance(interrupt, StopRequested) else signal.SIGINT)


def stop_reason(interrupt: KeyboardInterrupt) -> str:
    """How ``interrupt`` reads in the one-line message: 'interrupted' (Ctrl-C) or 'stopped by SIGTERM'."""
    return f"stopped by {interrupt}" if isinstance(interrupt, StopRequested) else "interrupted"
