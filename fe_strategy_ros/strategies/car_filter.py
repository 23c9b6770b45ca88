"""The car learner's filters: a batched Kalman filter over (level, bias, sensor bias) per race,
and a Bayesian mixture of them over how noisy the car's laps and its sensor are.

:class:`CarFilter` is what :class:`~.car_learner.CarLearner` runs for the energy and for the
heat. How much a car's laps spread and how noisy its sensor reads are not known before the
race, and the two must be told apart: a lap that spread more than assumed moves the level
for good (the rest of the race starts from it), a noisy reading does not. One scale for both
spreads, matched to the filter's surprise, cannot tell them apart: with a perfect SOC sensor
and 2 % per-lap spread (twice the prior) it fell to about 0.3, the filter took its
per-lap spread for 0.5 %, trusted its own prediction, and on the last lap its energy
estimate lagged the readings by 0.16 kWh (3.6 of its standard deviations): the SDP ran flat
in 30 of 9,858 finishable races. The mixture instead runs one filter per pair of scales
``(q, r)`` of :data:`PROCESS_SCALES` x :data:`SENSOR_SCALES` (multiple-model adaptive
estimation), weighs each by the likelihood of its innovations (Bayes' rule, from equal
weights) and gives the weighted estimate with the spread between the filters added to its
variance, so the margin covers what the laps have not yet decided.
"""

from __future__ import annotations

import numpy as np

#: scales of the prior's per-lap spread variance (sd x 0.1, 0.5, 1, 2, 4) and of its sensor
#: noise variance (sd x 0.1, 0.5, 1, 2) among which the mixture chooses
PROCESS_SCALES = (0.01, 0.25, 1.0, 4.0, 16.0)
SENSOR_SCALES = (0.01, 0.25, 1.0, 4.0)
#: per lap, the weight any hypothesis keeps at least (so that a car that changes mid-race,
#: or a run of laps that favoured a wrong pair, can still move the weights)
WEIGHT_FLOOR = 1e-4


class KalmanRows:
    """Linear Kalman filter over (level, bias, sensor bias), one per row, each with its own
    fixed scales ``q_scale`` of the process spread it is given and ``r_scale`` of the reading
    noise; :meth:`update` returns each row's innovation log-likelihood."""

    def __init__(self, level, level_var, bias_mean, bias_sd, sensor_sd, noise_sd, q_scale,
                 r_scale):
        b = level.shape[0]
        self.q_scale, self.r_scale = q_scale, r_scale
        self.x = np.zeros((b, 3))
        self.x[:, 0], self.x[:, 1] = level, bias_mean
        self.p = np.zeros((b, 3, 3))
        self.p[:, 0, 0] = level_var
        self.p[:, 1, 1] = bias_sd ** 2
        self.p[:, 2, 2] = sensor_sd ** 2
        self.r = noise_sd ** 2

    def predict(self, u, coupled, spread_sd, drift_sd=0.0):
        """level += u + coupled x bias, spread ``spread_sd`` (x sqrt(q_scale)): ``coupled`` is
        the part of ``u`` that the bias scales (all of a racing lap, the driving part of a
        neutralised one)."""
        f = np.zeros_like(self.p)
        f[:, 0, 0] = f[:, 1, 1] = f[:, 2, 2] = 1.0
        f[:, 0, 1] = coupled
        self.x = np.einsum("bij,bj->bi", f, self.x)
        self.x[:, 0] += u
        q = np.zeros_like(self.p)
        q[:, 0, 0] = self.q_scale * np.asarray(spread_sd) ** 2
        q[:, 1, 1] = drift_sd ** 2
        self.p = np.einsum("bij,bjk,blk->bil", f, self.p, f) + q

    def update(self, y) -> np.ndarray:
        """Reading ``y = level + sensor bias + noise``; the log-likelihood of its innovation."""
        h = np.array([1.0, 0.0, 1.0])
        s = np.einsum("i,bij,j->b", h, self.p, h) + self.r_scale * self.r
        k = np.einsum("bij,j->bi", self.p, h) / s[:, None]
        innov = y - self.x @ h
        self.x = self.x + k * innov[:, None]
        self.p = self.p - np.einsum("bi,j,bjk->bik", k, h, self.p)
        self.p = 0.5 * (self.p + np.transpose(self.p, (0, 2, 1)))
        return -0.5 * (np.log(2.0 * np.pi * s) + innov ** 2 / s)


class CarFilter:
    """Per race, the mixture of :class:`KalmanRows` over the noise hypotheses: ``level``,
    ``bias`` and ``p`` (covariance) are the weighted estimates, the filters' spread included."""

    def __init__(self, level, level_var, bias_mean, bias_sd, sensor_sd, noise_sd,
                 pairs: list[tuple[float, float]] | None = None):
        """``pairs``: the (process, sensor) scales to choose among (default: every pair of
        :data:`PROCESS_SCALES` x :data:`SENSOR_SCALES`; ``[(1, 1)]``: the spreads as given)."""
        b = np.asarray(level).shape[0]
        if pairs is None:
            pairs = [(q, r) for q in PROCESS_SCALES for r in SENSOR_SCALES]
        self.batch, self.n_models = b, len(pairs)
        qs, rs = (np.tile([p[i] for p in pairs], b) for i in (0, 1))
        self.rows = KalmanRows(np.repeat(level, self.n_models), level_var, bias_mean, bias_sd,
                               sensor_sd, noise_sd, qs, rs)
        self.log_w = np.full((b, self.n_models), -np.log(self.n_models))

    def _per_row(self, v):
        return np.repeat(np.broadcast_to(np.asarray(v, dtype=float), (self.batch,)),
                         self.n_models)

    def predict(self, u, coupled, spread_sd, drift_sd=0.0):
        self.rows.predict(self._per_row(u), self._per_row(coupled), self._per_row(spread_sd),
                          drift_sd)

    def update(self, y, learn_noise: bool = True):
        """Every hypothesis's filter takes the reading; ``learn_noise``: reweigh them by it
        (not for the grid reading, which only anchors the sensor)."""
        ll = self.rows.update(self._per_row(y)).reshape(self.batch, self.n_models)
        if learn_noise:
            lw = self.log_w + ll
            lw -= lw.max(axis=1, keepdims=True)
            w = np.exp(lw)
            w /= w.sum(axis=1, keepdims=True)
            w = (1.0 - WEIGHT_FLOOR * self.n_models) * w + WEIGHT_FLOOR
            self.log_w = np.log(w)

    @property
    def weights(self) -> np.ndarray:
        return np.exp(self.log_w)

    def _mix(self, mean_rows, var_rows):
        """Per race: the weighted mean and variance (within and between the filters)."""
        w = self.weights
        m = mean_rows.reshape(self.batch, self.n_models)
        mean = (w * m).sum(axis=1)
        var = (w * (var_rows.reshape(self.batch, self.n_models)
                    + (m - mean[:, None]) ** 2)).sum(axis=1)
        return mean, var

    @property
    def level(self):
        return self._mix(self.rows.x[:, 0], self.rows.p[:, 0, 0])[0]

    @property
    def bias(self):
        return self._mix(self.rows.x[:, 1], self.rows.p[:, 1, 1])[0]

    @property
    def bias_sd(self):
        return np.sqrt(self._mix(self.rows.x[:, 1], self.rows.p[:, 1, 1])[1])

    @property
    def process_scale(self):
        """The weighted scale of the per-lap spread variance (1: the prior's)."""
        return (self.weights * self.rows.q_scale.reshape(self.batch, self.n_models)).sum(1)

    def spread_to_go(self, to_spend, lap_var):
        """Sd of the level after spending ``to_spend`` more (model units) with a spread of
        variance ``lap_var`` (x each hypothesis's process scale): the estimate, the bias over
        it, the spread, and the filters' disagreement."""
        s = self._per_row(to_spend)
        p, x = self.rows.p, self.rows.x
        var = (p[:, 0, 0] + s ** 2 * p[:, 1, 1] + 2 * s * p[:, 0, 1]
               + self.rows.q_scale * self._per_row(lap_var))
        return np.sqrt(np.maximum(self._mix(x[:, 0] + s * x[:, 1], var)[1], 0.0))
