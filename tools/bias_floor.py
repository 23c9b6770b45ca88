"""How well can the energy bias be known after lap k? The learner's error against a filter told
the car profile's spreads (docs/robustness.md, "Learnt energy bias").

Usage: bash tools/dev.sh run python tools/bias_floor.py PROFILE N SEED
e.g.   ... typical 2000 1

Races the baseline strategist (the bias estimate hardly depends on the strategist) on N races of
the robustness study's SC law (seed SEED), each on its own car of PROFILE drawn as the study
draws it, and prints the absolute error of the learnt energy bias after laps 5, 10 and 20
(median, p90, share within 0.5 %) for two learners: the shipped one (its priors assume nothing
of the car: bias sd 3 %, SOC sensor bias sd 0.3 %) and the same filter told the profile's
spreads (a Gaussian prior with the variance of the profile's uniform bias ranges, its SOC
sensor and per-lap spreads). The second is what the best linear estimate reaches on that car,
the floor the first can approach without being told the profile.
"""

import sys

import numpy as np

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.strategies.car_learner import CarLearner, CarPrior
from fe_strategy_ros.strategies.registry import make_strategy
from fe_strategy_ros.studies.montecarlo import draw_cars
from fe_strategy_ros.studies.robustness import scenarios

LAPS = (5, 10, 20)


def told_prior(p: car_model.CarProfile) -> CarPrior:
    """The prior of a filter that knows the profile (uniform ranges as their sd)."""
    def sd(lo_hi) -> float:
        lo, hi = lo_hi
        return max((hi - lo) / np.sqrt(12.0), 1e-6)

    return CarPrior(energy_bias_mean=float(np.mean(p.energy_bias)),
                    energy_bias_sd=sd(p.energy_bias), energy_lap_sd=max(p.sigma_e, 1e-6),
                    soc_sensor_bias_sd=sd(p.soc_sensor_bias),
                    soc_sensor_noise_sd=max(p.soc_sensor_sigma, 1e-6),
                    learn_noise_scales=False)


def errors(track, prof, n: int, seed: int, prior: CarPrior | None) -> dict[int, np.ndarray]:
    scen = scenarios(track, n, seed)
    car = draw_cars(prof, list(range(n)), track, seed)
    inner = make_strategy("baseline", track, learn_car=False)
    learner = CarLearner(inner, prior=prior, sc_reserve_quantile=0.99, spend_at_flag=True,
                         neutral_energy_known=True)
    simulate(track, ScenarioBatch.from_scenarios(scen, track.laps), learner, car=car)
    hist = learner.learnt_history()
    return {k: 100.0 * np.abs(hist[k - 1] - car.energy_bias) for k in LAPS}


def main(argv: list[str]) -> int:
    if len(argv) != 3 or not argv[1].isdigit() or not argv[2].isdigit() or int(argv[1]) < 1:
        print(__doc__)
        return 2
    profile, n, seed = argv[0], int(argv[1]), int(argv[2])
    track = load_track("marrakesh")
    try:
        prof = car_model.load_profile(profile, track=track.name)
    except ConfigError as exc:
        print(f"bias_floor: {exc}", file=sys.stderr)
        return 2
    for label, prior in (("shipped priors", None), ("told the profile", told_prior(prof))):
        err = errors(track, prof, n, seed, prior)
        cells = [f"lap {k}: median {np.median(e):.3f} %, p90 {np.percentile(e, 90):.3f} %, "
                 f"within 0.5 % {np.mean(e <= 0.5):.1%}" for k, e in err.items()]
        print(f"{profile}, {n} races, seed {seed}, {label}: " + "; ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
