"""Execution backends for the embarrassingly parallel studies (Monte Carlo, PSO swarms).

``LocalBackend``: processes on this machine (``workers <= 1``: in this process, nothing to
start). ``DaskBackend``: an existing Dask distributed cluster, given its scheduler address
(``tcp://host:8786``). Why Dask and not Ray: pure Python from PyPI (no native object store or
raylet binaries to match across machines), the scheduler is one ``dask scheduler`` command,
futures retry on a lost worker (``retries``), and a local test cluster starts in-process on
127.0.0.1 in a second. See docs/scale.md.

Both return results in the order of the inputs: a study cuts its work into the same tasks
whatever the backend, so the numbers are identical for any backend and number of workers.
Ctrl-C, and SIGTERM / SIGHUP while a map runs (what a job scheduler sends), cancel what is
queued and raise ``KeyboardInterrupt``.

No worker outlives its parent: a local worker is born with a parent-death signal
(``prctl(PR_SET_PDEATHSIG, SIGKILL)``), so the kernel ends it when the study's process dies of
anything, SIGKILL (the OOM killer) included. On a Dask cluster the workers are the cluster's;
a SIGKILLed client's connection closes and the scheduler releases (cancels) its futures.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from fe_strategy_ros.core.validation import ConfigError

#: Retries of a task whose worker died (Dask); local processes die with the run.
DASK_RETRIES = 3
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Worker initializer: SIGKILL this process when its parent dies (Linux; elsewhere the
    pool's own broken-pipe exit remains). A parent already gone: exit at once. The stop
    signals get their default action back (a forked worker inherits the map's handlers)."""
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


@contextlib.contextmanager
def stop_signals_interrupt():
    """SIGTERM / SIGHUP raise KeyboardInterrupt in the main thread while the block runs, so a
    map cancels its queued work (the workers are stopped, not left running)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(progress: Callable | None, total: int, desc: str):
    return progress(total=total, desc=desc) if progress else _NoBar()


class LocalBackend:
    """``workers`` local processes (kept for the backend's lifetime), or this process."""

    def __init__(self, workers: int = 2):
        if int(workers) < 1:
            raise ConfigError(f"workers = {workers!r}: out of range, expected an integer >= 1")
        self.workers = int(workers)
        self._pool = None

    def describe(self) -> str:
        return f"local, {self.workers} process{'es' if self.workers > 1 else ''}"

    def map(self, fn: Callable, items: Sequence, weights: Sequence[int] | None = None,
            progress: Callable | None = None, desc: str = "") -> list:
        """``[fn(x) for x in items]``; ``weights`` advance the progress bar per task."""
        weights = list(weights) if weights is not None else [1] * len(items)
        bar = _bar(progress, sum(weights), desc)
        try:
            with stop_signals_interrupt():
                return self._map(fn, items, weights, bar)
        finally:
            bar.close()

    def _map(self, fn, items, weights, bar) -> list:
        if self.workers <= 1:
            out = []
            for x, w in zip(items, weights, strict=True):
                out.append(fn(x))
                bar.update(w)
            return out
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, initializer=die_with_parent,
                                             initargs=(os.getpid(),))
        futures = [self._pool.submit(fn, x) for x in items]
        where = {f: i for i, f in enumerate(futures)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    bar.update(weights[where[f]])
        except BaseException:
            for f in pending:
                f.cancel()
            self.close(cancel=True)
            raise
        return [f.result() for f in futures]

    def close(self, cancel: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=not cancel, cancel_futures=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(cancel=exc[0] is not None)


class DaskBackend:
    """Tasks on a Dask distributed cluster; a task on a lost worker is rerun (``retries``)."""

    def __init__(self, address: str, retries: int = DASK_RETRIES):
        try:
            from distributed import Client
        except ImportError:  # pragma: no cover - dask is a declared dependency
            raise ConfigError(f"cluster = {address!r}: dask[distributed] is not installed "
                              "(pip install 'dask[distributed]')") from None
        try:
            self.client = Client(address, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cluster = {address!r}: no Dask scheduler answers there "
                              f"({exc}); start one with 'dask scheduler' and "
                              f"'dask worker {address}'") from None
        self.address, self.retries = address, retries
        self.workers = max(len(self.client.scheduler_info().get("workers", {})), 1)

    def describe(self) -> str:
        return f"dask {self.address}, {self.workers} workers"

    def map(self, fn: Callable, items: Sequence, weights: Sequence[int] | None = None,
            progress: Callable | None = None, desc: str = "") -> list:
        from distributed import as_completed

        weights = list(weights) if weights is not None else [1] * len(items)
        bar = _bar(progress, sum(weights), desc)
        futures = self.client.map(fn, list(items), pure=False, retries=self.retries)
        where = {f.key: i for i, f in enumerate(futures)}
        try:
            with stop_signals_interrupt():
                for f in as_completed(futures):
                    bar.update(weights[where[f.key]])
                return self.client.gather(futures)
        except BaseException:
            self.client.cancel(futures)
            raise
        finally:
            bar.close()

    def close(self, cancel: bool = False) -> None:
        self.client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_backend(cluster: str | None = None, workers: int = 2):
    """``cluster`` (a scheduler address) picks Dask; otherwise ``workers`` local processes."""
    if cluster:
        if not str(cluster).startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
            raise ConfigError(f"cluster = {cluster!r}: expected a Dask scheduler address such "
                              f"as tcp://host:8786")
        return DaskBackend(cluster)
    return LocalBackend(workers)
