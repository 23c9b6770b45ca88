"""The DP step's inner loop compiled (numba): :func:`.solver._q_mode` with every candidate made
and compared in registers instead of in whole-grid numpy temporaries.

The same numbers, bit for bit, as the numpy recursion it replaces (``solver._best_numpy``,
``_q_mode(..., compiled=False)``: the reference, and what runs where numba is missing): every
candidate is the same products and sums in the same order (``lo * (1 - w) + hi * w``, then
``+ weight * lap time``), compiled without fast-math (no fused multiply-add, no
reassociation), and a minimum is exact in whatever order it is taken
(``tests/test_dp_kernel.py``). The ex-post bound of a race costs about 35 ms of CPU against
0.11 s (``fe-strategy bench --only bound``).
"""

from __future__ import annotations

import importlib.util
import time

import numpy as np

#: numba is a dependency (setup.py, package.xml); without it the DP runs the numpy reference
AVAILABLE = importlib.util.find_spec("numba") is not None
#: seconds of the numpy DP step after which a process loads the compiled one. Loading costs
#: about 0.8 s (numba's import and its first call, the machine code cached); a process that
#: solves one small DP (a strategist node building its tables: 1.3 s on numpy, 1.6 s with the
#: load) stays on numpy, a study or a fine grid switches early. The numbers are the same.
LOAD_AFTER_S = 2.0
_COMPILED: dict = {}
_NUMPY_S = [0.0]  # this process's numpy DP-step time so far


def wanted() -> bool:
    """Does this process run the compiled step now (loaded, or enough numpy work done)?"""
    return AVAILABLE and (bool(_COMPILED) or _NUMPY_S[0] >= LOAD_AFTER_S)


def numpy_time(seconds: float) -> None:
    """Count ``seconds`` of numpy DP step towards :data:`LOAD_AFTER_S`."""
    _NUMPY_S[0] += seconds


def load() -> float:
    """Load the compiled step now (a caller that times it, or knows it will solve much);
    the seconds it took (0 if loaded before or numba is missing)."""
    t0 = time.perf_counter()
    if AVAILABLE and not _COMPILED:
        t_shift(np.zeros((1, 2, 2)), np.zeros(1), 1, 1, 1, 0.0, False, 0, 1e-9)
        be_min(np.zeros((1, 4, 2)), np.zeros(1), np.zeros((1, 1)), 1, 0, 2, 1e-9)
        return time.perf_counter() - t0
    return 0.0


def _compiled(fn):
    """``fn`` compiled on first use (numba's import, ~0.4 s, is paid only by what runs a DP;
    the machine code is cached beside this file, so a later process loads it)."""
    out = _COMPILED.get(fn)
    if out is None:
        import numba

        try:
            out = numba.njit(cache=True, nogil=True, boundscheck=False)(fn)
        except RuntimeError:  # no writable cache location: compiled anew by each process
            out = numba.njit(nogil=True, boundscheck=False)(fn)
        _COMPILED[fn] = out
    return out


def t_shift(v_next, r, pad_t, pad_s, end, pad_value, edge, j0, snap):
    """:func:`_t_shift`, compiled."""
    return _compiled(_t_shift)(v_next, r, pad_t, pad_s, end, pad_value, edge, j0, snap)


def be_min(by_tm, s, cost, pad_s, i0, ns, snap):
    """:func:`_be_min`, compiled."""
    return _compiled(_be_min)(by_tm, s, cost, pad_s, i0, ns, snap)


def _t_shift(v_next, r, pad_t, pad_s, end, pad_value, edge, j0, snap):
    """``solver._by_tm``: the T-shifted values of every TM point, laid [TM, SOC + pads,
    targets x T] with ``pad_s`` SOC cells in front (``pad_value``, or the edge if ``edge``) and
    ``end`` edge cells behind."""
    tg, ns, nt = v_next.shape
    n_j = nt - j0
    out = np.empty((r.shape[0], pad_s + ns + end, tg * n_j))
    for m in range(r.shape[0]):
        pos = pad_t + r[m]
        f = int(np.floor(pos + snap))
        w = pos - f
        w1 = 1.0 - w
        copy = abs(w) < snap
        for i in range(ns):
            row = out[m, pad_s + i]
            for t in range(tg):
                src = v_next[t, i]
                for j in range(n_j):
                    q = f + j0 + j - pad_t  # T index of the lower cell in v_next
                    lo = src[min(q, nt - 1)] if q >= 0 else (src[0] if edge else pad_value)
                    if copy:
                        row[t * n_j + j] = lo
                    else:
                        q += 1
                        hi = src[min(q, nt - 1)] if q >= 0 else (src[0] if edge else pad_value)
                        row[t * n_j + j] = lo * w1 + hi * w
        for i in range(pad_s):
            for c in range(tg * n_j):
                out[m, i, c] = out[m, pad_s, c] if edge else pad_value
        for i in range(pad_s + ns, pad_s + ns + end):
            for c in range(tg * n_j):
                out[m, i, c] = out[m, pad_s + ns - 1, c]
    return out


def _be_min(by_tm, s, cost, pad_s, i0, ns, snap):
    """min over (BE b, TM m) of the SOC-shifted ``by_tm[m]`` + ``cost[b, m]``, on SOC nodes
    >= ``i0``: [SOC, targets x T]. Each (b, m) writes a fresh buffer from the last (a
    compare-and-store in place compiles to masked stores, several times slower)."""
    n_tm, _, row = by_tm.shape
    n_i = ns - i0
    best = np.full((n_i, row), np.inf)
    bufs = np.empty((2, row))
    for b in range(s.shape[0]):
        pos = pad_s + s[b]
        f = int(np.floor(pos + snap)) + i0
        w = pos - (f - i0)
        w1 = 1.0 - w
        copy = abs(w) < snap
        for i in range(n_i):
            src = best[i]
            for m in range(n_tm):
                dst = best[i] if m == n_tm - 1 else bufs[m % 2]
                c = cost[b, m]
                lo = by_tm[m, f + i]
                if copy:
                    for j in range(row):
                        v = lo[j] + c
                        o = src[j]
                        dst[j] = v if v < o else o
                else:
                    hi = by_tm[m, f + 1 + i]
                    for j in range(row):
                        v = lo[j] * w1 + hi[j] * w + c
                        o = src[j]
                        dst[j] = v if v < o else o
                src = dst
    return best

