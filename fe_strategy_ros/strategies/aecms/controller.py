"""A-ECMS lap controller (paper section 4.1, eq. 6), vectorised over races.

At each lap and for each race, eq. 6

    J = (1 - s_SOC)(1 - s_T) * lap_time + s_SOC * dSOC + s_T * dT_rel,
    dT_rel = dT / (T_max - T(0)),

is minimised over a (BE_lap, TM) candidate grid, once with the normal-mode multipliers and
once with the attack-mode (AM = 2) multipliers of Table 1.

Sign convention: ``dSOC`` is the SOC *depletion* of the lap, a positive number
(``alpha_SOC * BE_lap / kWh_batt``), so a larger s_SOC penalises energy use; ``dT`` is the
temperature rise of eq. 2 (positive). T(0) is the race's initial battery temperature.

Implementation: with A = (1 - s_SOC)(1 - s_T) > 0, J = A * (F + lam * S + mu * T) with
lam = s_SOC / A and mu = s_T / (A * (T_max - T(0))); F, S, T are the candidates' lap time,
depletion and heating, computed once per track. All candidates of both modes are scored in one
float32 matrix product ``[1, lam, mu] @ [F; S; T]`` per block of races; the float32 winner is
then re-scored in float64 together with its 3 x 3 neighbours on the grid, which settles
near-ties exactly and reproducibly. The safety layer masks candidates by per-race caps on the
depletion and on the heating (see :mod:`.safety`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fe_strategy_ros.core import plant
from fe_strategy_ros.core.track import Track

#: default candidate grid of the eq.-6 minimisation: BE_lap and TM points over their ranges
N_BE_DEFAULT, N_TM_DEFAULT = 33, 31
BLOCK_RACES = 512  # races scored per matrix product (keeps the block in cache)
BLOCK_RACES_SEPARABLE = 4096
REFINE_BE, REFINE_TM = 1, 3  # half-widths of the exact float64 re-scoring window
SEPARABLE_TOL_S = 0.01  # f is treated as g(BE) + h(TM) when the residual is below this
_DI, _DJ = (a.ravel() for a in np.meshgrid(np.arange(-REFINE_BE, REFINE_BE + 1),
                                           np.arange(-REFINE_TM, REFINE_TM + 1), indexing="ij"))


def eq6_cost(s_soc, s_t, lap_time_s, d_soc, d_temp_c, temp_span_c):
    """Eq. 6: A-ECMS lap cost. ``d_soc`` > 0 is depletion; ``temp_span_c`` = T_max - T(0)."""
    s_soc = np.asarray(s_soc, dtype=float)
    s_t = np.asarray(s_t, dtype=float)
    return ((1.0 - s_soc) * (1.0 - s_t) * np.asarray(lap_time_s) + s_soc * np.asarray(d_soc)
            + s_t * np.asarray(d_temp_c) / np.asarray(temp_span_c))


@dataclass(frozen=True)
class CandidateGrid:
    """(BE_lap, TM) candidates and their lap time, depletion and heating in both modes.

    Arrays ``f_s``, ``dsoc``, ``dtemp_c`` have shape ``[2, n_be * n_tm]`` (mode 0 normal,
    mode 1 attack), candidate ``c = i_be * n_tm + j_tm``.
    """

    be_lap_kwh: np.ndarray
    thermal_mode: np.ndarray
    f_s: np.ndarray
    dsoc: np.ndarray
    dtemp_c: np.ndarray
    be_axis_dsoc: np.ndarray  # [2, n_be] depletion of each BE value per mode
    tm_axis_dtemp_c: np.ndarray  # [2, n_tm] heating of each TM value per mode
    _m32: np.ndarray  # [3, 2 * C] float32, centred features for the scoring product
    sep_g: np.ndarray  # [2, n_be] separable part of f along BE (per mode)
    sep_h: np.ndarray  # [2, n_tm] separable part of f along TM (per mode)
    sep_residual_s: float  # max |f - g - h| over the grid
    separable: bool

    @property
    def n_be(self) -> int:
        return self.be_lap_kwh.size

    @property
    def n_tm(self) -> int:
        return self.thermal_mode.size

    @property
    def n_candidates(self) -> int:
        return self.n_be * self.n_tm

    @classmethod
    def build(cls, track: Track, n_be: int = N_BE_DEFAULT,
              n_tm: int = N_TM_DEFAULT) -> CandidateGrid:
        if n_be < 2 or n_tm < 2:
            raise ValueError("the candidate grid needs at least 2 BE and 2 TM values")
        be = np.linspace(track.be_lap_min_kwh, track.be_lap_max_kwh, n_be)
        tm = np.linspace(track.thermal_mode_min, track.thermal_mode_max, n_tm)
        be2, tm2 = np.meshgrid(be, tm, indexing="ij")
        f, s, t = [], [], []
        for attack_on in (False, True):
            d_soc, d_temp, lt = plant.lap_dynamics(track, be2.ravel(), tm2.ravel(), attack_on)
            f.append(np.asarray(lt, dtype=float))
            s.append(-np.asarray(d_soc, dtype=float))
            t.append(np.asarray(d_temp, dtype=float))
        f, s, t = np.array(f), np.array(s), np.array(t)
        feats = []
        for arr in (f, s, t):  # centre per mode: shifts J by a per-race constant only
            feats.append((arr - arr.mean(axis=1, keepdims=True)).reshape(-1))
        m32 = np.array(feats, dtype=np.float32)
        be_axis = s.reshape(2, n_be, n_tm)[:, :, 0]
        tm_axis = t.reshape(2, n_be, n_tm)[:, 0, :]
        f3 = f.reshape(2, n_be, n_tm)
        g = f3.mean(axis=2)
        h = f3.mean(axis=1) - f3.mean(axis=(1, 2))[:, None]
        resid = float(np.abs(f3 - g[:, :, None] - h[:, None, :]).max())
        return cls(be, tm, f, s, t, be_axis, tm_axis, m32, g, h, resid,
                   resid <= SEPARABLE_TOL_S)

    def minimise(self, lam, mu, mode: int | None = None, cap_dsoc=None, cap_dtemp_c=None):
        """Per race, the candidate minimising F + lam * S + mu * T in each mode.

        ``lam``, ``mu`` ``[N]``; optional caps ``[N, 2]`` (per mode) mask candidates whose
        depletion / heating exceed them. Returns ``(index [N, 2], value [N, 2])``, value
        ``+inf`` where no candidate is left; ``mode`` restricts the work to one mode
        (the other column is then +inf).
        """
        lam = np.asarray(lam, dtype=float)
        mu = np.asarray(mu, dtype=float)
        n = lam.shape[0]
        idx = np.zeros((n, 2), dtype=np.int64)
        val = np.full((n, 2), np.inf)
        masked = cap_dsoc is not None or cap_dtemp_c is not None
        modes = (0, 1) if mode is None else (mode,)
        c = self.n_candidates
        block = BLOCK_RACES_SEPARABLE if self.separable else BLOCK_RACES
        for lo in range(0, n, block):
            hi = min(n, lo + block)
            if not self.separable:
                x = np.empty((hi - lo, 3), dtype=np.float32)
                x[:, 0] = 1.0
                x[:, 1] = lam[lo:hi]
                x[:, 2] = mu[lo:hi]
            for m in modes:
                pen = self._penalty(m, cap_dsoc, cap_dtemp_c, lo, hi) if masked else (0.0, 0.0)
                if self.separable:
                    # f = g(BE) + h(TM) (+ residual <= sep_residual_s): two 1-D problems.
                    s_be = self.sep_g[m][None, :] + lam[lo:hi, None] * self.be_axis_dsoc[m][None]
                    s_tm = (self.sep_h[m][None, :]
                            + mu[lo:hi, None] * self.tm_axis_dtemp_c[m][None])
                    s_be = s_be + pen[0]
                    s_tm = s_tm + pen[1]
                    bi = np.argmin(s_be, axis=1)
                    tj = np.argmin(s_tm, axis=1)
                    rows = np.arange(hi - lo)
                    ok = np.isfinite(s_be[rows, bi]) & np.isfinite(s_tm[rows, tj])
                    best = bi * self.n_tm + tj
                else:
                    score = x @ self._m32[:, m * c:(m + 1) * c]
                    if masked:
                        score = score.reshape(hi - lo, self.n_be, self.n_tm)
                        score += pen[0][:, :, None]
                        score += pen[1][:, None, :]
                        score = score.reshape(hi - lo, c)
                    best = np.argmin(score, axis=1)
                    ok = np.isfinite(score[np.arange(hi - lo), best])
                i, v = self._refine(m, best, lam[lo:hi], mu[lo:hi],
                                    cap_dsoc, cap_dtemp_c, lo, hi)
                idx[lo:hi, m] = i
                val[lo:hi, m] = np.where(ok, v, np.inf)
        return idx, val

    def _penalty(self, m, cap_dsoc, cap_dtemp_c, lo, hi):
        n = hi - lo
        pen_be = np.zeros((n, self.n_be), dtype=np.float32)
        pen_tm = np.zeros((n, self.n_tm), dtype=np.float32)
        if cap_dsoc is not None:
            bad = self.be_axis_dsoc[m][None, :] > cap_dsoc[lo:hi, m][:, None]
            pen_be[bad] = np.inf
        if cap_dtemp_c is not None:
            bad = self.tm_axis_dtemp_c[m][None, :] > cap_dtemp_c[lo:hi, m][:, None]
            pen_tm[bad] = np.inf
        return pen_be, pen_tm

    def _refine(self, m, best, lam, mu, cap_dsoc, cap_dtemp_c, lo, hi):
        """Exact float64 re-scoring of the winner and its grid neighbours (REFINE_WINDOW)."""
        bi, bj = np.divmod(best, self.n_tm)
        ni = np.clip(bi[:, None] + _DI[None, :], 0, self.n_be - 1)
        nj = np.clip(bj[:, None] + _DJ[None, :], 0, self.n_tm - 1)
        cand = ni * self.n_tm + nj
        score = (self.f_s[m][cand] + lam[:, None] * self.dsoc[m][cand]
                 + mu[:, None] * self.dtemp_c[m][cand])
        if cap_dsoc is not None:
            score = np.where(self.dsoc[m][cand] > cap_dsoc[lo:hi, m][:, None], np.inf, score)
        if cap_dtemp_c is not None:
            score = np.where(self.dtemp_c[m][cand] > cap_dtemp_c[lo:hi, m][:, None], np.inf,
                             score)
        # Neighbours are listed in increasing candidate index, so argmin breaks ties towards the
        # lowest index whatever the batch: results never depend on how races are grouped.
        order = np.argmin(score, axis=1)
        rows = np.arange(cand.shape[0])
        return cand[rows, order], score[rows, order]
