"""Ctrl-C and SIGTERM: one meaning everywhere.

Both signals mean "stop now, keep what is safely complete".  The command line installs one
handler for both (:func:`handling`, in :func:`pneumaopt.cli.main`); it records the signal and
raises :class:`Interrupted`, a :class:`KeyboardInterrupt`, in the main thread.  Every command then
unwinds the same way: what is complete (a tuning journal, its history) is written on the way out,
what would come from an interrupted solve (a fitted plant, a tuned config) is not, and the command
line prints one line on stderr and exits with status 130.

Numerical libraries swallow the exception: a CasADi solver (IPOPT, Bonmin) turns a
``KeyboardInterrupt`` raised while it runs into a return status such as
``NonIpopt_Exception_Thrown`` and returns normally, NLopt into a forced stop, NOMAD catches Ctrl-C
itself.  The signal is therefore also kept as a flag: code that calls such a library calls
:func:`check` right after it (and solver callbacks read :func:`requested`), so an interrupted solve
is never mistaken for a failed one ("solver-failed" steps, a "not converged" fit, a failed tuning
evaluation).

:func:`deferred` holds the exception back (the flag is still set) while a few lines must complete
together, e.g. appending one journal record; it is raised when the block ends.
"""
from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["Interrupted", "handling", "requested", "check", "deferred", "foreign", "note", "clear", "signal_name"]

_state = {"signal": None, "defer": 0}


def signal_name(signum) -> str:
    try:
        return signal.Signals(signum).name
    except (ValueError, TypeError):
        return str(signum)


class Interrupted(KeyboardInterrupt):
    """Raised for Ctrl-C (SIGINT) or SIGTERM.

    signal : the signal's name ("SIGINT", "SIGTERM")
    saved  : what the interrupted command wrote before stopping (one phrase; "" for nothing)
    """

    def __init__(self, signal: str = "SIGINT", saved: str = ""):
        self.signal = signal
        self.saved = saved
        super().__init__(f"interrupted ({signal})")

    def message(self, command: str = "") -> str:
        """The one line the command line prints."""
        what = f"{command} " if command else ""
        how = "Ctrl-C" if self.signal == "SIGINT" else self.signal
        return f"interrupted: {what}stopped by {how}; " + (self.saved or "nothing was written")

    @classmethod
    def from_exception(cls, exc: BaseException, saved: str = "") -> "Interrupted":
        """An :class:`Interrupted` for ``exc`` (a plain KeyboardInterrupt is a SIGINT), ``saved`` set."""
        name = exc.signal if isinstance(exc, Interrupted) else (requested() or "SIGINT")
        return cls(name, saved)


def _handler(signum, frame):
    name = signal_name(signum)
    if _state["signal"] is None:
        _state["signal"] = name
    if _state["defer"] == 0:
        raise Interrupted(name)


def requested() -> str | None:
    """The name of the signal received (``"SIGINT"``, ``"SIGTERM"``), or None."""
    return _state["signal"]


def note(signum_or_name) -> None:
    """Record an interrupt that a library caught itself (NOMAD's Ctrl-C)."""
    if _state["signal"] is None:
        _state["signal"] = signum_or_name if isinstance(signum_or_name, str) else signal_name(signum_or_name)


def check() -> None:
    """Raise :class:`Interrupted` if a signal was received (call it after a library that swallows it)."""
    if _state["signal"] is not None and _state["defer"] == 0:
        raise Interrupted(_state["signal"])


def clear() -> None:
    """Forget a received signal (a new command starts afresh)."""
    _state["signal"] = None


@contextlib.contextmanager
def deferred(reraise: bool = True):
    """Hold :class:`Interrupted` back until the block ends (the signal is recorded at once), then
    raise it (``reraise``) — or leave that to the caller, which writes what is complete first."""
    _state["defer"] += 1
    try:
        yield
    finally:
        _state["defer"] -= 1
    if reraise:
        check()


@contextlib.contextmanager
def handling(restore: bool = True):
    """Install the handler for SIGINT and SIGTERM while the block runs, then restore the previous
    handlers — or, with ``restore`` False (a process that exits right after the block), ignore the
    signals from then on: the work is done, and a signal in the last instants must not kill the
    process with a traceback or turn its exit status into -2.  A no-op outside the main thread and
    inside an outer :func:`handling` block."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is _handler:
        yield                                   # not ours to install, or installed by an outer block
        return
    clear()
    old = {}
    for sig in (signal.SIGINT, getattr(signal, "SIGTERM", None)):
        if sig is not None:
            old[sig] = signal.signal(sig, _handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h if restore else signal.SIG_IGN)
        clear()


@contextlib.contextmanager
def foreign(stop_words: tuple[str, ...] = ()):
    """Around a library that installs a SIGINT handler of its own and leaves it behind (Bonmin/Cbc
    stop with ``USER_INTERRUPT``, NOMAD with ``Ctrl-C``): the Python handlers are put back after the
    call.  Yields a function ``stopped(status)`` that records an interrupt when the library's
    status text contains one of ``stop_words`` (the library caught the Ctrl-C itself), so that
    :func:`check` raises it."""
    main = threading.current_thread() is threading.main_thread()
    saved = {}
    if main:
        for sig in (signal.SIGINT, getattr(signal, "SIGTERM", None)):
            if sig is not None:
                saved[sig] = signal.getsignal(sig)

    def stopped(status) -> bool:
        text = str(status).lower()
        if any(w.lower() in text for w in stop_words):
            note("SIGINT")
            return True
        return False
    try:
        yield stopped
    finally:
        for sig, h in saved.items():
            if h is not None:
                signal.signal(sig, h)
