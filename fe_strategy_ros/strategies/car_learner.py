"""Learn the real car online and keep a margin to the flag sized from what is still unknown.

Any strategist plans with the model of eq. 1-2. :class:`CarLearner` wraps one and, lap by lap,
estimates from what the car reports how the car differs from that model, then hands the inner
strategist the state *in the model's units*, less a margin:

* energy: a Kalman filter per race over (E, m, c) (a mixture of them over how much the car's
  laps spread and how noisy its sensor is, :mod:`.car_filter`): the energy really used E
  [kWh], the energy bias m (the car draws (1 + m) x the model's energy) and the SOC sensor's
  bias c [kWh]; the
  reading is ``battery_kwh * (1 - SOC_reported) = E + c + noise``, the grid is E = 0. A lap of
  model energy u (a_SOC x BE) moves E by u (1 + m) with a spread u sigma_e; a neutralised lap
  under the paper's rules by the rules' deduction plus its driving energy x (1 + m), so an SC
  costs the filter nothing it had learnt; under other rules (whose price of a neutralised lap,
  a restart deduction included, is not the model's) by its model energy with a wide spread,
  so the filter re-anchors on the readings after it;
* heat: the same filter over (T, h, d): temperature, heating bias (eq. 2's rise x (1 + h)) and
  the temperature sensor's bias;
* margin (a chance constraint): with z the one-sided normal quantile of ``finish_risk``, the
  energy kept is z x the standard deviation of the energy the rest of the race will really draw
  (the estimate of E, the bias over the energy still to spend, the per-lap spread of the laps to
  go); likewise the heat margin;
* safety-car reserve (``sc_reserve_quantile``, :mod:`.sc_reserve`): the extra energy of the SC
  laps the rest of the race holds at that quantile is held back too, so that an SC the
  strategist cannot foresee can still be paid for; on a car that needs less than the model
  the rules' deduction the model view under-prices is held back too; the margin and the
  reserve never take more than keeps the model's race finishable;
* the inner strategist sees SOC' = (E_batt - E - margin_E) / ((1 + m) E_batt) and
  T' = T_max - (T_max - T - margin_T) / (1 + h): spending all of SOC' in the model spends the
  real energy less the margin.

The priors are what the strategist assumes of *any* car, not a profile's values. When the car
is the model the readings agree with the prediction, the bias estimates stay at 0 and their
uncertainty shrinks, so the margin falls lap by lap (to the last laps' spread).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from statistics import NormalDist

import numpy as np

from fe_strategy_ros.core.plant import Command
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies.car_filter import CarFilter
from fe_strategy_ros.strategies.interface import Strategist


@dataclass(frozen=True)
class CarPrior:
    """What the learner assumes of any real car before lap 1 (standard deviations)."""

    energy_bias_mean: float = 0.0  # m as the team knows it before the race
    energy_bias_sd: float = 0.03  # m
    energy_lap_sd: float = 0.01  # per lap, relative (a driver hits a target to ~1 %)
    soc_sensor_bias_sd: float = 0.003  # SOC units
    soc_sensor_noise_sd: float = 0.002  # SOC units, per reading
    heat_bias_mean: float = 0.0
    heat_bias_sd: float = 0.10  # h
    heat_lap_sd: float = 0.05  # per lap, relative
    temp_sensor_bias_sd_c: float = 0.2
    temp_sensor_noise_sd_c: float = 0.1
    neutral_energy_sd_kwh: float = 1.5  # a neutralised lap: the rules' energy, not the model's
    neutral_heat_sd_c: float = 0.3
    bias_drift_sd: float = 0.0  # per lap random walk of the biases (0: constant per race)
    #: laps of the bias's uncertainty the margin covers: a bias error is corrected lap by lap
    #: as it is learnt, except on the last laps (energy: BE can drop to BE_min on any lap;
    #: heat: TM can take off at most 1 - 0.95^3 = 14 % of a lap's heating, so more laps; 10
    #: left 6 of the 9,684 finishable `typical` races of seed 1 over T_max by 0.01-0.34 C
    #: under the SDP, 14 leaves 1)
    adapt_laps_energy: int = 3
    adapt_laps_heat: int = 14
    #: learn how much the laps spread and how noisy the sensors are (:mod:`.car_filter`);
    #: False: take the spreads above as they are (a filter told the car)
    learn_noise_scales: bool = True


class CarLearner(Strategist):
    """Wraps ``inner``: learns the car from the reports and plans it with a margin."""

    def __init__(self, inner, finish_risk: float = 1e-3, prior: CarPrior | None = None,
                 sc_reserve_quantile: float = 0.0, spend_at_flag: bool = True,
                 neutral_energy_known: bool = False):
        if not 0.0 < finish_risk < 0.5:
            raise ValueError(f"finish_risk = {finish_risk!r}: expected a probability in (0, 0.5)")
        self.inner, self.finish_risk = inner, float(finish_risk)
        self.sc_reserve_quantile = max(float(sc_reserve_quantile), 0.0)
        self._sc_table: tuple | None = None  # (track name, laps, [N + 1] kWh, [N + 1] SC laps)
        self.spend_at_flag = bool(spend_at_flag)  # only where the race distance is fixed
        #: a neutralised lap draws the rules' deduction + its driving energy x the car's bias
        #: (the paper's rules); else the rules' price is not the model's
        self.neutral_energy_known = bool(neutral_energy_known)
        self.prior = prior or CarPrior()
        self.z = NormalDist().inv_cdf(1.0 - self.finish_risk)
        self.name = getattr(inner, "name", type(inner).__name__)
        self.warnings = list(getattr(inner, "warnings", []))
        self._e = self._t = None
        self._last: tuple | None = None  # (lap, be, attack_mode request, sc) of the last decision
        self.margins: tuple[np.ndarray, np.ndarray] | None = None

    def __getattr__(self, name):  # tables, refine, ... of the inner strategist
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    # -- learning ---------------------------------------------------------------------------
    def _start(self, track: Track, obs: Observation) -> None:
        pr, kwh, st = self.prior, track.battery_kwh, obs.state
        b = st.batch
        y = kwh * (1.0 - st.soc)
        # on the grid the battery is full (E = 0): the reading anchors the sensor; taken over
        # mid-race (a restarted node) the energy used is unknown: the reading decides it
        pairs = None if pr.learn_noise_scales else [(1.0, 1.0)]
        self._e = CarFilter(np.zeros(b), 0.0 if obs.lap == 1 else kwh ** 2,
                            pr.energy_bias_mean, pr.energy_bias_sd, pr.soc_sensor_bias_sd * kwh,
                            pr.soc_sensor_noise_sd * kwh, pairs)
        self._e.update(y, learn_noise=False)
        self._t = CarFilter(st.battery_temp_c, pr.temp_sensor_bias_sd_c ** 2 + 5.0 ** 2,
                            pr.heat_bias_mean, pr.heat_bias_sd, pr.temp_sensor_bias_sd_c,
                            pr.temp_sensor_noise_sd_c, pairs)
        self._t.update(st.battery_temp_c, learn_noise=False)
        self.bias_history: list[np.ndarray] = []  # energy bias estimate after each lap
        #: what it learnt from, lap by lap: (the report, the last command before it)
        self._trace: list[tuple] = [(obs, None)]

    def _learn(self, track: Track, obs: Observation) -> None:
        """Fold in the lap just driven: predict it from the last command, update on the report."""
        pr, kwh, st = self.prior, track.battery_kwh, obs.state
        _lap, be, tm, sc = self._last
        am = track.attack
        attack_on = st.am_last == 2
        a_soc = np.where(attack_on, am.soc_mult, 1.0)
        a_t = np.where(attack_on, am.temp_mult, 1.0)
        scm = track.safety_car
        u_e = np.where(sc, scm.energy_kwh_per_lap, a_soc * be)
        if self.neutral_energy_known:  # the rules' deduction exactly, the driving part the car's
            drive = scm.drive_energy_kwh_per_lap
            g_e = np.where(sc, drive, u_e)
            sd_e = np.where(sc, drive, u_e) * pr.energy_lap_sd
        else:  # the rules price a neutralised lap their own way: re-anchor on the readings
            g_e = np.where(sc, 0.0, u_e)
            sd_e = np.where(sc, pr.neutral_energy_sd_kwh, u_e * pr.energy_lap_sd)
        self._e.predict(u_e, g_e, sd_e, pr.bias_drift_sd)
        self._e.update(kwh * (1.0 - st.soc))
        u_t = np.where(sc, -track.safety_car.cooling_c_per_lap,
                       a_t * track.temp_rise_c_per_lap * track.thermal_base ** tm)
        self._t.predict(u_t, np.where(sc, 0.0, u_t),
                        np.where(sc, pr.neutral_heat_sd_c, u_t * pr.heat_lap_sd), pr.bias_drift_sd)
        self._t.update(st.battery_temp_c)

    # -- deciding ---------------------------------------------------------------------------
    def model_view(self, track: Track, obs: Observation) -> Observation:
        """Learn from ``obs`` and return what the inner strategist plans on."""
        if obs.lap == 1 or self._e is None or self._e.batch != obs.state.batch:
            self._start(track, obs)  # a new race (or batch): nothing learnt carries over
        elif self._last is not None and self._last[0] == obs.lap - 1:
            self._trace.append((obs, self._last))
            self._learn(track, obs)
            self.bias_history.append(self._e.bias.copy())
        pr, kwh, st = self.prior, track.battery_kwh, obs.state
        laps_to_go = np.maximum(np.asarray(obs.laps_left, dtype=float), 1.0)
        m = np.clip(self._e.bias, -0.5, 0.5)
        left_kwh = kwh - self._e.level
        lap_kwh = np.maximum(left_kwh, 0.0) / (1.0 + m) / laps_to_go
        a_e = np.minimum(laps_to_go, pr.adapt_laps_energy)
        e_margin = self.z * self._e.spread_to_go(a_e * lap_kwh,
                                                 a_e * (lap_kwh * pr.energy_lap_sd) ** 2)
        sc_now = np.broadcast_to(np.asarray(obs.sc_now, dtype=bool), m.shape)
        sc_kwh = self._sc_reserve(track, laps_to_go - 1.0, sc_now, m)
        # never more than keeps the model's race finishable (else no plan exists at all); the
        # car's margin first, then the SC reserve
        e_room = np.maximum(left_kwh - (1.0 + m) * track.be_lap_min_kwh * laps_to_go, 0.0)
        e_margin = np.clip(e_margin, 0.0, e_room)
        sc_kwh = np.clip(sc_kwh, 0.0, e_room - e_margin)
        soc_model = (left_kwh - e_margin - sc_kwh) / ((1.0 + m) * kwh)
        h = np.clip(self._t.bias, -0.5, 0.5)
        t_max = track.battery_temp_max_c
        headroom = t_max - self._t.level
        lap_heat = track.temp_rise_c_per_lap * (1.0 + h)  # a lap's heating at TM 0, learnt
        a_t = np.minimum(laps_to_go, pr.adapt_laps_heat)
        t_margin = self.z * self._t.spread_to_go(a_t * track.temp_rise_c_per_lap,
                                                 a_t * (lap_heat * pr.heat_lap_sd) ** 2)
        t_room = headroom - (1.0 + h) * track.min_heating_c_per_lap * laps_to_go
        t_margin = np.clip(t_margin, 0.0, np.maximum(t_room, 0.0))
        temp_model = t_max - (headroom - t_margin) / (1.0 + h)
        self.margins = (e_margin, t_margin)
        self.sc_reserve = sc_kwh
        seen = replace(st, soc=soc_model, battery_temp_c=temp_model,
                       energy_used_kwh=(1.0 - soc_model) * kwh)
        return replace(obs, state=seen)

    def decide(self, track: Track, obs: Observation) -> Command:
        view = self.model_view(track, obs)
        cmd = self.inner.decide(track, view)
        b = obs.state.batch
        be = np.clip(np.broadcast_to(np.asarray(cmd.be_lap_kwh, float), (b,)),
                     track.be_lap_min_kwh, track.be_lap_max_kwh)
        tm = np.clip(np.broadcast_to(np.asarray(cmd.thermal_mode, float), (b,)),
                     track.thermal_mode_min, track.thermal_mode_max)
        be = np.where(np.isfinite(be), be, track.be_lap_min_kwh)
        tm = np.where(np.isfinite(tm), tm, track.thermal_mode_max)
        sc = np.broadcast_to(np.asarray(obs.sc_now, dtype=bool), (b,)).copy()
        raised = self._spend_at_flag(track, obs, view, cmd, be) if self.spend_at_flag else be
        if np.any(raised > be):
            cmd = replace(cmd, be_lap_kwh=raised)
            be = raised
        self._last = (obs.lap, be, tm, sc)
        self._view = view
        return cmd

    def continue_race(self, track: Track, old) -> None:
        """Take over the race ``old`` (a learner with other options: a parameter set on the
        node mid-race) is driving: the reports and commands it learnt from are learnt again
        with this learner's priors, so nothing learnt is lost and a new prior counts as if
        it had been given before lap 1. Anything else than a learner in a race: nothing."""
        trace = getattr(old, "_trace", None) if isinstance(old, CarLearner) else None
        if not trace:
            return
        self._e = self._t = None  # learnt from the race's first report on, whatever came before
        for obs, last in trace:
            self._last = last
            self.model_view(track, obs)
        self._last, self._view = old._last, None

    @staticmethod
    def _spend_at_flag(track: Track, obs: Observation, view: Observation, cmd: Command, be):
        """BE raised to what the laps after this one could no longer spend: energy left at the
        flag is worth nothing, and BE moves no heat (eq. 2), so a faster lap costs nothing the
        race needs. For a fixed distance only (``spend_at_flag``: a timed race's laps are an
        estimate); the view's energy already excludes the margin and the SC reserve; later
        laps are counted at BE_max in attack mode (the most they could draw), so the floor
        never overspends."""
        am = track.attack
        attack = np.broadcast_to(np.asarray(cmd.attack_mode), be.shape) == 2
        a_now = np.where(attack, am.soc_mult, 1.0)
        laps_after = np.maximum(np.asarray(obs.total_laps) - obs.lap, 0)
        left_kwh = view.state.soc * track.battery_kwh
        floor = (left_kwh - laps_after * am.soc_mult * track.be_lap_max_kwh) / a_now
        return np.maximum(be, np.minimum(floor, track.be_lap_max_kwh))

    def _sc_tables(self, track: Track) -> tuple[np.ndarray, np.ndarray]:
        """(reserve [kWh], SC laps at :data:`NEUTRAL_BIAS_QUANTILE`) by laps after this one."""
        key = (track.name, track.laps)
        if self._sc_table is None or self._sc_table[:2] != key:
            from fe_strategy_ros.strategies.sc_reserve import reserve_kwh_table, reserve_laps_table

            self._sc_table = (*key, reserve_kwh_table(track, self.sc_reserve_quantile),
                              reserve_laps_table(track, NEUTRAL_BIAS_QUANTILE))
        return self._sc_table[2], self._sc_table[3]

    def _sc_reserve(self, track: Track, laps_after, sc_now, m) -> np.ndarray:
        """The energy held back for SCs to come with ``laps_after`` laps after this one [kWh]:
        the SC reserve (:mod:`.sc_reserve`, ``sc_reserve_quantile``), plus, on a car that needs
        less than the model (m < 0), what the model view under-prices the rules' deduction by:
        the inner strategist prices an SC lap at (1 + m) x its model energy, but the deduction
        is not scaled (-m x the deduction per SC lap, over this lap if neutralised and the SC
        laps to come at :data:`NEUTRAL_BIAS_QUANTILE`)."""
        out = np.zeros(np.shape(laps_after))
        if self.sc_reserve_quantile <= 0.0 and not self.neutral_energy_known:
            return out
        kwh_table, laps_table = self._sc_tables(track)
        i = np.clip(np.asarray(laps_after), 0, len(kwh_table) - 1).astype(np.int64)
        if self.sc_reserve_quantile > 0.0:
            out = out + kwh_table[i]
        if self.neutral_energy_known:
            out = out + np.maximum(-m, 0.0) * track.safety_car.deduction_kwh_per_lap * (
                laps_table[i] + np.asarray(sc_now))
        return out

    def learnt_history(self) -> list:
        return self.bias_history

    def learnt(self) -> dict[str, np.ndarray] | None:
        """Per race: the bias estimates, their standard deviations and the margins kept (None
        before the first decision)."""
        e, t = self._e, self._t
        if e is None or self.margins is None:
            return None
        e_margin, t_margin = self.margins
        return {"energy_bias_est": e.bias.copy(), "energy_bias_sd": e.bias_sd,
                "heat_bias_est": t.bias.copy(), "heat_bias_sd": t.bias_sd,
                "car_energy_margin_kwh": e_margin.copy(), "car_thermal_margin_c": t_margin.copy()}

    def explain(self, track: Track, obs: Observation, cmd: Command | None = None) -> dict | None:
        """The inner strategist's reasons for its decision (on the model view), the margins to
        the flag on the car as it reports itself, and what was learnt of the car."""
        view = getattr(self, "_view", None)
        if view is None or view.lap != obs.lap:
            view = self.model_view(track, obs)
        why = getattr(self.inner, "explain", None)
        if why is None:
            return None
        out = dict(why(track, view, cmd))
        real = why(track, obs, cmd)
        out["energy_margin_kwh"], out["thermal_margin_c"] = (real["energy_margin_kwh"],
                                                             real["thermal_margin_c"])
        got = self.learnt()
        out.update(got)
        inner_sc = np.nan_to_num(np.asarray(out.get("sc_reserve_kwh", 0.0), dtype=float))
        out["sc_reserve_kwh"] = inner_sc + self.sc_reserve
        if "note" in out:
            out["note"] = [
                f"car m {100 * m:+.2f}+-{100 * sd:.2f} %, h {100 * h:+.1f} %, keeps "
                f"{e:.2f} kWh / {t:.1f} C" + (f", SC reserve {r:.2f} kWh" if r > 0 else "")
                + f"; {n}" for m, sd, h, e, t, r, n in zip(
                    got["energy_bias_est"], got["energy_bias_sd"], got["heat_bias_est"],
                    got["car_energy_margin_kwh"], got["car_thermal_margin_c"], self.sc_reserve,
                    out["note"], strict=True)]
        return out


#: the quantile of the SC laps to come over which a car that needs less than the model keeps the
#: deduction its model view under-prices (:meth:`CarLearner._sc_reserve`)
NEUTRAL_BIAS_QUANTILE = 0.999

#: the car differs from the model when a bias is past this and past 2 standard deviations
WARN_ENERGY_BIAS = 0.015
WARN_HEAT_BIAS = 0.05


def car_warning(learnt: dict | None, i: int = 0) -> str:
    """One line for a pit wall when race ``i``'s car differs from the model ("" if not)."""
    if not learnt:
        return ""
    out = []
    for key, limit, what in (("energy", WARN_ENERGY_BIAS, "energy"),
                             ("heat", WARN_HEAT_BIAS, "heating")):
        est = float(np.asarray(learnt[f"{key}_bias_est"]).reshape(-1)[i])
        sd = float(np.asarray(learnt[f"{key}_bias_sd"]).reshape(-1)[i])
        if abs(est) > limit and abs(est) > 2 * sd:
            out.append(f"the car uses {100 * est:+.1f} % {what} against the model "
                       f"(+- {100 * sd:.1f} %)")
    return "; ".join(out)
