"""Equivalence-factor tables s_SOC(SOC, T, lap) and s_T(SOC, T, lap) (paper section 4.1-4.2).

Each factor is a 5 x 5 x 5 table over (SOC, battery temperature, lap) with the breakpoints of
Table 2 by default, read by trilinear interpolation (inputs clipped to the breakpoints). The
tables may carry leading batch dimensions: ``s_soc`` of shape ``[P, 5, 5, 5]`` holds P particles
of the PSO, and :func:`interpolate` maps each race to its table through ``table_index``.

Flattening order (parameter files, PSO position vectors): C order over (soc, temp, lap), i.e.
``flat[25 * i_soc + 5 * i_temp + i_lap]``; a PSO particle is ``[s_soc.ravel(), s_t.ravel()]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fe_strategy_ros.core.laptime import bracket

#: Table 2 breakpoints.
SOC_BREAKPOINTS = (0.0, 0.25, 0.5, 0.75, 1.0)
TEMP_BREAKPOINTS_C = (20.0, 29.5, 39.0, 48.5, 58.0)
LAP_BREAKPOINTS = (1.0, 9.0, 18.0, 27.0, 35.0)

#: Equivalence factors live in [0, S_MAX]: at s = 1 the lap-time weight (1 - s) of eq. 6 is 0.
S_MAX = 1.0 - 1e-9


@dataclass(frozen=True)
class EquivalenceTables:
    """s_SOC and s_T tables ``[..., n_soc, n_temp, n_lap]`` and their breakpoints."""

    s_soc: np.ndarray
    s_t: np.ndarray
    soc_bp: np.ndarray = field(default_factory=lambda: np.asarray(SOC_BREAKPOINTS))
    temp_bp_c: np.ndarray = field(default_factory=lambda: np.asarray(TEMP_BREAKPOINTS_C))
    lap_bp: np.ndarray = field(default_factory=lambda: np.asarray(LAP_BREAKPOINTS))

    def __post_init__(self):
        for name in ("s_soc", "s_t", "soc_bp", "temp_bp_c", "lap_bp"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        shape = (self.soc_bp.size, self.temp_bp_c.size, self.lap_bp.size)
        if self.s_soc.shape[-3:] != shape or self.s_t.shape != self.s_soc.shape:
            raise ValueError(f"tables of shape {self.s_soc.shape} / {self.s_t.shape} do not "
                             f"match the breakpoints {shape}")

    @property
    def table_shape(self) -> tuple[int, int, int]:
        return self.s_soc.shape[-3:]

    @property
    def n_tables(self) -> int:
        """Number of tables in the batch (1 for an unbatched pair)."""
        return int(np.prod(self.s_soc.shape[:-3], dtype=np.int64))

    @property
    def n_values(self) -> int:
        """Values per table pair: 250 with Table 2's 5 x 5 x 5 breakpoints."""
        return 2 * int(np.prod(self.table_shape))

    @classmethod
    def constant(cls, s_soc: float, s_t: float, **bp) -> EquivalenceTables:
        shape = tuple(len(bp.get(k, d)) for k, d in (("soc_bp", SOC_BREAKPOINTS),
                                                     ("temp_bp_c", TEMP_BREAKPOINTS_C),
                                                     ("lap_bp", LAP_BREAKPOINTS)))
        return cls(np.full(shape, float(s_soc)), np.full(shape, float(s_t)), **bp)

    @classmethod
    def from_vectors(cls, x: np.ndarray, **bp) -> EquivalenceTables:
        """PSO positions ``[..., 250]`` -> tables (first half s_SOC, second half s_T)."""
        x = np.asarray(x, dtype=float)
        shape = tuple(len(bp.get(k, d)) for k, d in (("soc_bp", SOC_BREAKPOINTS),
                                                     ("temp_bp_c", TEMP_BREAKPOINTS_C),
                                                     ("lap_bp", LAP_BREAKPOINTS)))
        n = int(np.prod(shape))
        if x.shape[-1] != 2 * n:
            raise ValueError(f"expected {2 * n} values per particle, got {x.shape[-1]}")
        lead = x.shape[:-1]
        return cls(x[..., :n].reshape(lead + shape), x[..., n:].reshape(lead + shape), **bp)

    def to_vectors(self) -> np.ndarray:
        """Inverse of :meth:`from_vectors`: ``[..., 250]`` in C order over (soc, temp, lap)."""
        lead = self.s_soc.shape[:-3]
        return np.concatenate([self.s_soc.reshape(lead + (-1,)),
                               self.s_t.reshape(lead + (-1,))], axis=-1)

    def breakpoints(self) -> dict[str, np.ndarray]:
        return {"soc_bp": self.soc_bp, "temp_bp_c": self.temp_bp_c, "lap_bp": self.lap_bp}

    def select(self, i: int) -> EquivalenceTables:
        """Table pair ``i`` of a batch (flattened over the leading dimensions)."""
        shape = self.table_shape
        return EquivalenceTables(self.s_soc.reshape((-1,) + shape)[i],
                                 self.s_t.reshape((-1,) + shape)[i], **self.breakpoints())


def interpolate(tables: EquivalenceTables, soc, battery_temp_c, lap,
                table_index=None) -> tuple[np.ndarray, np.ndarray]:
    """Trilinear interpolation of (s_SOC, s_T) at each race's (SOC, T, lap) (section 4.2).

    ``soc`` and ``battery_temp_c`` are ``[batch]``; ``lap`` a scalar or ``[batch]``;
    ``table_index`` ``[batch]`` picks the table of a batch of tables for each race (default:
    table 0, i.e. the single table). Inputs outside the breakpoints are clipped to them.
    """
    soc = np.atleast_1d(np.asarray(soc, dtype=float))
    temp = np.broadcast_to(np.asarray(battery_temp_c, dtype=float), soc.shape)
    lap = np.broadcast_to(np.asarray(lap, dtype=float), soc.shape)
    ns, nt, nl = tables.table_shape
    idx = (np.zeros(soc.shape, dtype=np.int64) if table_index is None
           else np.broadcast_to(np.asarray(table_index, dtype=np.int64), soc.shape))
    i, wi = bracket(tables.soc_bp, soc)
    j, wj = bracket(tables.temp_bp_c, temp)
    k, wk = bracket(tables.lap_bp, lap)
    flat_soc = tables.s_soc.reshape(-1)
    flat_t = tables.s_t.reshape(-1)
    base = idx * (ns * nt * nl) + i * (nt * nl) + j * nl + k
    out_soc = np.zeros(soc.shape)
    out_t = np.zeros(soc.shape)
    for di, fi in ((0, 1 - wi), (1, wi)):
        for dj, fj in ((0, 1 - wj), (1, wj)):
            fij = fi * fj
            for dk, fk in ((0, 1 - wk), (1, wk)):
                pos = base + di * (nt * nl) + dj * nl + dk
                w = fij * fk
                out_soc += w * flat_soc[pos]
                out_t += w * flat_t[pos]
    return out_soc, out_t
