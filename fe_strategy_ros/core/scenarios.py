"""Race scenarios: initial battery temperature T0 and safety-car (SC) periods.

The paper's 12 training/test scenarios (section 4.2, Table 3) and a seeded random generator whose
defaults are the F1 2014-2019 statistics of TUMFTM/race-simulation (``racesim/input/parameters/
pars_mcs.ini``, the source the paper cites for SC durations; see docs/model.md;
no Formula E statistics are published, so these are labelled, configurable defaults).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fe_strategy_ros.core.validation import ConfigError

#: initial battery temperatures T0 a scenario may start from [C] (CLI, nodes, options)
T0_RANGE_C = (-30.0, 80.0)
T0_RANGE_TEXT = f"[{T0_RANGE_C[0]:g}, {T0_RANGE_C[1]:g}]"


@dataclass(frozen=True)
class Scenario:
    """One race: ``t0_c`` and SC periods as ``(start_lap, laps)`` with 1-based laps.

    ``fcy_periods``: Full Course Yellow periods, the same way; a neutralisation
    like the SC with its own lap time (:mod:`.regulations`). Periods may not overlap.
    """

    t0_c: float
    sc_periods: tuple[tuple[int, int], ...] = ()
    name: str = ""
    fcy_periods: tuple[tuple[int, int], ...] = ()

    def sc_mask(self, laps: int) -> np.ndarray:
        """Boolean [laps]: True on laps run behind the SC (:meth:`validate` refuses periods
        past the flag)."""
        return _mask(self.sc_periods, laps)

    def fcy_mask(self, laps: int) -> np.ndarray:
        """Boolean [laps]: True on laps run under Full Course Yellow."""
        return _mask(self.fcy_periods, laps)

    def label(self) -> str:
        if self.name:
            return self.name
        sc = ",".join(f"{s}-{s + n - 1}" for s, n in self.sc_periods) or "none"
        fcy = ",".join(f"{s}-{s + n - 1}" for s, n in self.fcy_periods)
        return f"T0={self.t0_c:g}C SC={sc}" + (f" FCY={fcy}" if fcy else "")

    def validate(self, laps: int) -> Scenario:
        """Raise naming the field when a period is outside the race or periods overlap."""
        if isinstance(self.t0_c, bool) or not isinstance(self.t0_c, (int, float, np.number)):
            raise ConfigError(f"t0_c = {self.t0_c!r}: expected a number in {T0_RANGE_TEXT}")
        if not np.isfinite(self.t0_c) or not T0_RANGE_C[0] <= self.t0_c <= T0_RANGE_C[1]:
            raise ConfigError(f"t0_c = {self.t0_c!r}: out of range, expected a number in "
                              f"{T0_RANGE_TEXT}")
        last_end = 0
        for i, (start, n) in enumerate(sorted(self.sc_periods + self.fcy_periods)):
            if not 1 <= start <= laps:
                raise ConfigError(f"sc_periods[{i}].start_lap = {start}: out of range, expected "
                                  f"an integer in [1, {laps}]")
            if n < 1:
                raise ConfigError(f"sc_periods[{i}].laps = {n}: out of range, expected an "
                                  f"integer >= 1")
            if start + n - 1 > laps:
                raise ConfigError(f"sc_periods[{i}].laps = {n}: the SC period {start}:{n} "
                                  f"ends on lap {start + n - 1}, past the flag; expected an "
                                  f"integer in [1, {laps - start + 1}] for a start on lap "
                                  f"{start} of {laps}")
            if start <= last_end:
                raise ConfigError(f"sc_periods[{i}].start_lap = {start}: overlaps the previous "
                                  f"SC period (ends on lap {last_end})")
            last_end = start + n - 1
        return self


def _mask(periods, laps: int) -> np.ndarray:
    mask = np.zeros(laps, dtype=bool)
    for start, n in periods:
        mask[start - 1:min(start - 1 + n, laps)] = True
    return mask


def sc_weights(sc_mask: np.ndarray, mu_sc: float) -> np.ndarray:
    """mu_SC(k) of eq. 3: ``mu_sc`` for laps before the first SC period, 1 from then on."""
    sc_mask = np.atleast_2d(sc_mask)
    before = np.cumsum(sc_mask, axis=-1) == 0
    has_sc = sc_mask.any(axis=-1, keepdims=True)
    return np.where(before & has_sc, mu_sc, 1.0)


@dataclass(frozen=True)
class ScenarioBatch:
    """A batch of scenarios as arrays: ``t0_c`` [B], ``sc`` [B, laps] (SC laps) and ``fcy``
    [B, laps] (FCY laps; ``None`` = none)."""

    t0_c: np.ndarray
    sc: np.ndarray
    scenarios: tuple[Scenario, ...] = ()
    fcy: np.ndarray | None = None

    @classmethod
    def from_scenarios(cls, scenarios: list[Scenario], laps: int) -> ScenarioBatch:
        for s in scenarios:
            s.validate(laps)
        fcy = None
        if any(s.fcy_periods for s in scenarios):
            fcy = np.array([s.fcy_mask(laps) for s in scenarios], dtype=bool).reshape(-1, laps)
        return cls(np.array([s.t0_c for s in scenarios], dtype=float),
                   np.array([s.sc_mask(laps) for s in scenarios], dtype=bool).reshape(-1, laps),
                   tuple(scenarios), fcy)

    @property
    def fcy_or_none(self) -> np.ndarray:
        """FCY mask, all False when the batch has none."""
        return np.zeros_like(self.sc) if self.fcy is None else self.fcy

    @property
    def batch(self) -> int:
        return self.t0_c.shape[0]

    def weights(self, mu_sc: float) -> np.ndarray:
        return sc_weights(self.sc, mu_sc)

    def repeat(self, n: int) -> ScenarioBatch:
        """Tile the batch n times (scenario-major inside each tile): used by the PSO."""
        return ScenarioBatch(np.tile(self.t0_c, n), np.tile(self.sc, (n, 1)),
                             self.scenarios * n,
                             None if self.fcy is None else np.tile(self.fcy, (n, 1)))


PAPER_T0_C = (22.0, 26.0, 30.0)
PAPER_SC_STARTS = (None, 7, 15, 23)
PAPER_SC_LAPS = 3


def paper_scenarios() -> list[Scenario]:
    """The 12 scenarios of section 4.2 / Table 3: T0 in {22, 26, 30} C x SC none, 7, 15, 23."""
    out = []
    for t0 in PAPER_T0_C:
        for start in PAPER_SC_STARTS:
            periods = () if start is None else ((start, PAPER_SC_LAPS),)
            sc = "noSC" if start is None else f"SC{start}-{start + PAPER_SC_LAPS - 1}"
            out.append(Scenario(t0, periods, name=f"T0={t0:g}C {sc}"))
    return out


@dataclass(frozen=True)
class ScenarioDistribution:
    """Random-scenario model. Defaults: F1 2014-2019 (TUMFTM/race-simulation pars_mcs.ini)."""

    t0_range_c: tuple[float, float] = (20.0, 30.0)  # the paper uses 22-30 C
    n_periods_p: tuple[float, ...] = (0.455, 0.413, 0.099, 0.033)
    p_start_lap1: float = 0.364
    start_bins_p: tuple[float, ...] = (0.136, 0.136, 0.08, 0.193, 0.091)
    duration_p: tuple[float, ...] = (0.0, 0.182, 0.25, 0.227, 0.193, 0.057, 0.068, 0.023,
                                     0.0, 0.0)
    min_gap_laps: float = 1.5
    max_duration_laps: int | None = None
    extra: dict = field(default_factory=dict)
    fcy_share: float = 0.0  # share of periods run as FCY (no FE statistics: a knob)

    def sample(self, rng: np.random.Generator, n: int, laps: int) -> list[Scenario]:
        """Draw ``n`` scenarios; every draw comes from ``rng``."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator")
        dur_p = np.asarray(self.duration_p, dtype=float)
        if self.max_duration_laps is not None:
            dur_p = dur_p[:self.max_duration_laps]
        dur_p = dur_p / dur_p.sum()
        n_p = np.asarray(self.n_periods_p) / np.sum(self.n_periods_p)
        start_p = np.concatenate([[self.p_start_lap1], self.start_bins_p])
        start_p = start_p / start_p.sum()
        out = []
        for _ in range(n):
            t0 = float(np.round(rng.uniform(*self.t0_range_c), 2))
            k = int(rng.choice(len(n_p), p=n_p))
            periods = self._periods(rng, k, laps, start_p, dur_p)
            if self.fcy_share > 0 and periods:  # no extra draw otherwise: old seeds unchanged
                fcy = rng.random(len(periods)) < self.fcy_share
                pairs = list(zip(periods, fcy, strict=True))
                out.append(Scenario(t0, tuple(p for p, f in pairs if not f),
                                    fcy_periods=tuple(p for p, f in pairs if f)))
                continue
            out.append(Scenario(t0, periods))
        return out

    def _periods(self, rng, k, laps, start_p, dur_p) -> tuple[tuple[int, int], ...]:
        nbins = len(start_p) - 1
        for _attempt in range(100):
            periods = []
            for _ in range(k):
                b = int(rng.choice(len(start_p), p=start_p))
                if b == 0:
                    start = 1
                else:  # uniform within the b-th race-progress bin, never the last lap
                    lo = (b - 1) / nbins * laps
                    hi = b / nbins * laps
                    start = int(np.clip(np.floor(rng.uniform(lo, hi)) + 1, 2, laps - 1))
                dur = int(rng.choice(len(dur_p), p=dur_p)) + 1
                periods.append((start, min(dur, laps - start + 1)))
            periods.sort()
            gaps_ok = all(b[0] - (a[0] + a[1] - 1) > self.min_gap_laps
                          for a, b in zip(periods, periods[1:], strict=False))
            if gaps_ok:
                return tuple(periods)
        return ()


#: Valencia-2021-LIKE stress patterns: several neutralisations, one ending late
#: (after the 40th minute on config/tracks/valencia_synthetic.yaml, ~96 s laps). Not the real
#: race's timeline, which we do not have lap by lap: (name, SC periods, FCY periods).
#: SC laws of the random races: the Monte Carlo's own (F1 2014-2019 periods of 1-6 laps: the
#: SDP's model of the SC) and one no strategist was tuned on: more and longer periods (3-10
#: laps), an SC on lap 1 less often, most periods late.
SC_LAWS: dict[str, ScenarioDistribution] = {
    "mc": ScenarioDistribution(max_duration_laps=6),
    "long_late": ScenarioDistribution(
        n_periods_p=(0.2, 0.4, 0.25, 0.15), p_start_lap1=0.1,
        start_bins_p=(0.05, 0.1, 0.15, 0.3, 0.4),
        duration_p=(0.0, 0.0, 0.15, 0.15, 0.15, 0.15, 0.1, 0.1, 0.1, 0.1)),
}


def sc_law(name: str, field_name: str = "--sc-law") -> ScenarioDistribution:
    """The SC law of that name (:data:`SC_LAWS`); ConfigError naming the field otherwise."""
    if name not in SC_LAWS:
        raise ConfigError(f"{field_name} = {name!r}: expected one of {', '.join(SC_LAWS)}")
    return SC_LAWS[name]


VALENCIA_PATTERNS = (
    ("five periods, late SC", ((1, 1), (8, 2), (19, 2), (24, 2)), ((14, 1),)),
    ("late SC only", ((24, 2),), ()),
    ("two early SCs + late SC", ((3, 2), (12, 2), (24, 2)), ()),
    ("three FCYs + late SC", ((25, 2),), ((6, 1), (15, 1), (21, 1))),
)
VALENCIA_T0_C = (24.0, 30.0)


def valencia_like_scenarios() -> list[Scenario]:
    """The Valencia-2021-like stress set: every pattern at each T0 (8 scenarios)."""
    return [Scenario(t0, sc, name=f"T0={t0:g}C {name}", fcy_periods=fcy)
            for name, sc, fcy in VALENCIA_PATTERNS for t0 in VALENCIA_T0_C]


def periods_of(mask) -> tuple[tuple[int, int], ...]:
    """((start_lap, laps), ...) of a per-lap SC (or FCY) mask, 1-based laps: the inverse of
    ``Scenario.sc_mask``."""
    out: list[list[int]] = []
    for k, on in enumerate(mask, start=1):
        if on and out and out[-1][0] + out[-1][1] == k:
            out[-1][1] += 1
        elif on:
            out.append([k, 1])
    return tuple((s, n) for s, n in out)
