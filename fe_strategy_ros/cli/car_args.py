"""``--car PROFILE``, ``--car-set KEY=VALUE`` and ``--car-seed N``: the real car a command races
(:mod:`fe_strategy_ros.core.car`), and how a race summary says what was learnt of it."""

from __future__ import annotations

import argparse

import numpy as np

from fe_strategy_ros.cli.args import int_arg
from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.track import Track


def add_car_args(p: argparse.ArgumentParser, seed_flag: bool = True,
                 study: bool = False) -> None:
    """The car flags; ``study``: every race of a batch gets its own car, drawn from (car seed,
    race index), the car seed defaulting to ``--seed`` (the robustness study's rule)."""
    p.add_argument("--car", default="exact", metavar="PROFILE",
                   help="the real car: a profile of config/cars/ (exact = the strategist's "
                        f"model itself; {', '.join(car_model.profile_names())}) or a YAML path")
    p.add_argument("--car-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one field of the car profile, repeatable, e.g. "
                        "--car-set energy_bias=0.02 (a fixed +2 %%) or sigma_e=0.02")
    if seed_flag:
        p.add_argument("--car-seed", type=int_arg(0, 2**31 - 1), default=None if study else 0,
                       help="seed of the car's draws (per-race biases, per-lap spreads)"
                            + ("; race i's car depends only on (car seed, i) (default: "
                               "--seed)" if study else ""))


def car_from_args(args, track: Track, race_id: int = 0):
    """``(profile, realisation)`` of the command's car (``realisation`` None: the model)."""
    prof = car_model.load_profile(args.car, args.car_set, track=track.name)
    if prof.is_exact:
        return prof, None
    seed = getattr(args, "car_seed", None)
    seed = getattr(args, "seed", 0) if seed is None else seed
    laps = race_rules.horizon_laps(track, track.regulations)
    return prof, car_model.draw(prof, [race_id], laps, int(seed or 0))


def study_car(args, track: Track) -> tuple[car_model.CarProfile, int]:
    """``(profile, car seed)`` of a study's ``--car``/``--car-set``/``--car-seed``, checked
    before any work (a bad profile: ConfigError naming the field)."""
    prof = car_model.load_profile(args.car, args.car_set, track=track.name)
    seed = args.car_seed if args.car_seed is not None else int(getattr(args, "seed", 0) or 0)
    return prof, int(seed)


def car_lines(race: dict, learnt: dict | None) -> list[str]:
    """What the car really was and what the strategist learnt of it, for people."""
    car = race.get("car")
    if not car:
        return []
    out = [f"car {car['profile']}: energy bias m = {100 * car['energy_bias']:+.2f} %, heating "
           f"bias h = {100 * car['heat_bias']:+.2f} %, lap-time offset "
           f"{car['lap_time_offset_s']:+.2f} s (the truth; the strategist was not told)"]
    if learnt:
        def one(key):
            return float(np.asarray(learnt[key]).reshape(-1)[0])
        out.append(f"learnt at the flag: m = {100 * one('energy_bias_est'):+.2f} +- "
                   f"{100 * one('energy_bias_sd'):.2f} %, h = {100 * one('heat_bias_est'):+.2f} "
                   f"+- {100 * one('heat_bias_sd'):.2f} %, margin kept "
                   f"{one('car_energy_margin_kwh'):.3f} kWh / {one('car_thermal_margin_c'):.2f} C")
    return out
