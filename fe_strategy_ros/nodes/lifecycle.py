"""Process lifecycle of the graph's nodes: start, signals, parent death (no ROS import).

Start (launcher side, :func:`child_preexec`): a node process is born with SIGINT, SIGTERM and
SIGHUP *blocked* (a signal sent while Python starts or imports stays pending, it cannot raise a
``KeyboardInterrupt`` traceback half-way through an import) and with a parent-death signal
(``prctl(PR_SET_PDEATHSIG, SIGTERM)``): the node is stopped whatever kills the launcher,
SIGKILL included.

Node side (:class:`StopFlag`): handlers that only *record* the signal, then the signals are
unblocked (a pending one is taken at once). The spin loop polls the flag; nothing is shut down
under the executor's feet, so no "failed to initialize wait set: the given context is not
valid". While the node is being built (``interruptible``) a signal raises KeyboardInterrupt so a
long start (a DP solve) ends at once - but never inside the import machinery or the JIT
compiler of the DP step (numba, llvmlite): a signal taken in one of importlib's weakref callbacks
or llvmlite's ctypes callbacks would print "Exception ignored ... KeyboardInterrupt" with a
traceback and be lost, so there the raise is retried every ``RETRY_S`` (SIGALRM) until Python is
out of it.
"""

from __future__ import annotations

import ctypes
import os
import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
RETRY_S = 0.01
_PR_SET_PDEATHSIG = 1


def child_preexec(parent_pid: int, death_signal: int = signal.SIGTERM):
    """``preexec_fn`` for a node subprocess: block the stop signals, die with the parent."""

    def preexec() -> None:
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(death_signal), 0, 0, 0)
        except (OSError, AttributeError):  # not Linux: the node's parent watchdog remains
            pass
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os._exit(1)

    return preexec


class StopFlag:
    """SIGINT/SIGTERM/SIGHUP recorded, never raised (except while ``interruptible``)."""

    def __init__(self):
        self.signum: int | None = None
        self.interruptible = False
        self.parent_pid = _parent_to_watch()

    def install(self) -> StopFlag:
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._handler)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        return self

    @staticmethod
    def hold() -> None:
        """Ignore the stop signals for the process's last steps: Python restores the default
        handlers while it finalises, and a signal then, taken by a DDS thread, would kill the
        process (-2, -15) instead of letting it exit with its code."""
        signal.setitimer(signal.ITIMER_REAL, 0)  # a pending interrupt retry, if any
        for sig in (*STOP_SIGNALS, signal.SIGALRM):
            signal.signal(sig, signal.SIG_IGN)

    def _handler(self, signum, frame) -> None:
        first = self.signum is None
        self.signum = self.signum or signum
        if first:
            self._interrupt(frame)

    def _interrupt(self, frame) -> None:
        """Raise KeyboardInterrupt if still ``interruptible``; in importlib or the JIT
        compiler, retry shortly."""
        if not self.interruptible:
            return
        if in_import_machinery(frame) or in_jit_compiler(frame):
            signal.signal(signal.SIGALRM, lambda _s, f: self._interrupt(f))
            signal.setitimer(signal.ITIMER_REAL, RETRY_S)
            return
        self.interruptible = False
        raise KeyboardInterrupt(f"signal {self.signum}")

    @property
    def stop(self) -> bool:
        """A signal came, or the launcher that started us is gone (watchdog)."""
        if self.signum is None and self.parent_pid and os.getppid() != self.parent_pid:
            self.signum = signal.SIGTERM
        return self.signum is not None


def _on_stack(frame, is_theirs) -> bool:
    """Is ``frame``, or a frame it was called from, code whose file ``is_theirs``?"""
    while frame is not None:
        if is_theirs(frame.f_code.co_filename):
            return True
        frame = frame.f_back
    return False


def in_import_machinery(frame) -> bool:
    """Is ``frame``, or a frame it was called from, importlib's own code?"""
    return _on_stack(frame, lambda f: f.startswith("<frozen importlib"))


#: the packages of the DP step's JIT compiler (solvers/dp/kernel.py), whose C side calls back
#: into Python through ctypes, where a raised exception is printed and dropped
_JIT_PACKAGES = tuple(f"{os.sep}{name}{os.sep}" for name in ("llvmlite", "numba"))


def in_jit_compiler(frame) -> bool:
    """Is ``frame``, or a frame it was called from, numba's or llvmlite's code?"""
    return _on_stack(frame, lambda f: any(p in f for p in _JIT_PACKAGES))


def _parent_to_watch() -> int | None:
    """The launcher's pid when it started us (``FE_STRATEGY_PARENT_PID``), else None."""
    raw = os.environ.get("FE_STRATEGY_PARENT_PID", "")
    return int(raw) if raw.isdigit() and int(raw) == os.getppid() else None
