"""The cars of ``fe-strategy race``: ``--car SPEC`` / ``--cars N`` / ``--car PROFILE`` (the real
car every car drives) into the launcher's :class:`CarConfig` list."""

from __future__ import annotations

import argparse

from fe_strategy_ros.cli.args import parse_sc
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes.launch_config import CarConfig

#: --car keys -> (CarConfig field, parser)
CAR_KEYS = {
    "name": ("name", str), "strategist": ("strategist", str), "t0": ("t0_c", float),
    "sc": ("sc_periods", lambda v: sorted(parse_sc(x) for x in v.split("+") if x)),
    "random_sc": ("random_sc", lambda v: v.lower() in ("1", "true", "yes")),
    "sc_law": ("sc_law", str),
    "seed": ("seed", int), "params": ("strategist_params", str),
    "fallback": ("fallback_policy", str), "command_timeout": ("command_timeout_s", float),
    "profile": ("car_profile", str),
}


def parse_car(text: str) -> dict:
    """``name=car23,strategist=sdp,t0=26,sc=15:3+20:2`` -> CarConfig fields; a bare name
    (``--car typical``) is the real car's profile (every car's, see ``--car-set``)."""
    if text and "=" not in text and "," not in text:
        return {"car_profile": text, "_profile_only": True}
    out = {}
    for item in (x.strip() for x in text.split(",") if x.strip()):
        key, sep, value = item.partition("=")
        if not sep or key not in CAR_KEYS:
            raise argparse.ArgumentTypeError(
                f"--car {text!r}: {item!r} is not KEY=VALUE with KEY one of "
                f"{', '.join(CAR_KEYS)}")
        field, conv = CAR_KEYS[key]
        try:
            out[field] = conv(value)
        except (ValueError, argparse.ArgumentTypeError) as exc:
            raise argparse.ArgumentTypeError(f"--car {text!r}: {key} = {value!r}: {exc}") \
                from None
    return out


def add_team_args(p) -> None:
    """--car-set, --namespace, --cars, --car, --root."""
    p.add_argument("--car-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one field of the car profile (--car PROFILE), repeatable, "
                        "e.g. energy_bias=0.02")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="the car's namespace (its topics: <root>/NS/car_state, ...)")
    p.add_argument("--cars", type=int, default=None, metavar="N",
                   help="race N cars (car1..carN unless named with --car)")
    p.add_argument("--car", type=parse_car, action="append", default=[], metavar="SPEC",
                   help="one car, repeatable: comma-separated KEY=VALUE with KEY in "
                        f"{', '.join(CAR_KEYS)}; sc periods joined by '+' (sc=15:3+25:2); "
                        "unset keys take the common options above. A bare PROFILE (--car "
                        "typical) is the real car every car drives: a profile of config/cars/ "
                        "or a YAML path (default exact: the model itself), drawn from --seed")
    p.add_argument("--root", default=None, metavar="NS",
                   help="root namespace of the run (default /fe_<race id>, unique per run so "
                        "runs sharing a domain never cross-talk; '/' = none)")


def car_profile(args) -> str | None:
    """The profile of ``--car PROFILE`` (the last one given), None if none."""
    named = [c["car_profile"] for c in args.car if c.get("_profile_only")]
    return named[-1] if named else None


def cars_from_args(args) -> list[CarConfig] | None:
    common = dict(strategist=args.strategist, t0_c=args.t0, sc_periods=sorted(args.sc) or None,
                  random_sc=args.random_sc, sc_law=args.sc_law, seed=args.seed,
                  strategist_params=args.params,
                  fallback_policy=args.fallback, command_timeout_s=args.command_timeout,
                  car_profile=car_profile(args), car_set=list(args.car_set) or None)
    args.car = [c for c in args.car if not c.get("_profile_only")]
    n = args.cars if args.cars is not None else len(args.car)
    if args.cars is not None and not 1 <= args.cars <= 16:
        raise ConfigError(f"--cars = {args.cars}: expected an integer in [1, 16]")
    if n < len(args.car):
        raise ConfigError(f"--cars = {n}: fewer than the {len(args.car)} --car given")
    if n == 0:
        return None
    if args.namespace:
        raise ConfigError(f"--namespace = {args.namespace!r}: with --cars/--car name each car "
                          f"(--car name=...)")
    specs = list(args.car) + [{}] * (n - len(args.car))
    return [CarConfig(**{**common, "name": f"car{i + 1}", **spec}) for i, spec in
            enumerate(specs)]
