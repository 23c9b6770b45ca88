"""Bad inputs and faults: every one is refused with exit code 2 (or ConfigError), the
field named, no traceback, and earlier outputs untouched.

Table-driven. CLI cases run in-process (``main(argv)``) against a folder of earlier outputs whose
bytes must not change; loader cases mutate the shipped track and params files one field at a
time. The ROS node parameters are checked through the validators the nodes call (the strategist
builders and the params validators), without starting ROS. See docs/reliability.md.
"""

from __future__ import annotations

import pytest
import yaml
from file_helpers import snapshot

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core import resources
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import load_track, resolve_track_path
from fe_strategy_ros.core.validation import ConfigError, read_yaml
from fe_strategy_ros.solvers.pso import PsoConfig
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.strategies.aecms.params import (
    load_params,
    options_from_parameters,
    tables_from_parameters,
)

EARLIER = ("result.json", "race.png", "race.mcap", "sweep.csv", "sweep.png", "table3.json",
           "table3.md", "fig_no_sc.png", "generalise.json", "montecarlo.json", "c.yaml",
           "c.history.json", "c.png", "c.ckpt.npz", "race.json", "bench.json")


def _track_dict() -> dict:
    return yaml.safe_load(resolve_track_path("marrakesh").read_text())


def _params_dict() -> dict:
    return yaml.safe_load(resources.default_aecms_params().read_text())


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    """Bad input files shared by the cases, and the folder of earlier outputs."""
    d = tmp_path_factory.mktemp("bad")
    out = d / "out"
    out.mkdir()
    for name in EARLIER:
        (out / name).write_bytes(f"earlier good {name}\n".encode())
    t = _track_dict()
    t["laps"] = 0
    (d / "badtrack.yaml").write_text(yaml.safe_dump(t))
    text = resolve_track_path("marrakesh").read_text()
    (d / "duptrack.yaml").write_text(text + "laps: 36\n")
    p = _params_dict()
    node = p["/**/aecms_strategist"]["ros__parameters"]
    node["s_t"] = node["s_t"][:10]
    (d / "badparams.yaml").write_text(yaml.safe_dump(p))
    p = _params_dict()
    p["/**/aecms_strategist"]["ros__parameters"]["sc_reserve"] = 2
    (d / "unkparams.yaml").write_text(yaml.safe_dump(p))
    (d / "dupparams.yaml").write_text(resources.default_aecms_params().read_text()
                                      + "    safety_layer: false\n")
    (d / "corrupt.npz").write_bytes(b"PK\x03\x04 not a zip at all")
    for name in ("result.json", "sweep.csv"):
        (d / "setdir" / name).mkdir(parents=True)
    return {"out": str(out), "file": str(out / "result.json"), "dir": str(d),
            "setdir": str(d / "setdir"),
            **{k: str(d / f"{k}.yaml") for k in ("badtrack", "duptrack", "badparams",
                                                  "unkparams", "dupparams")},
            "corrupt": str(d / "corrupt.npz")}


# (argv, text the message must contain: the field)
#: the error of a track name that is no file (what every --track refuses)
NO_TRACK = "track = 'nosuch': no such file, expected a track YAML path or one of marrakesh, "


CLI_CASES = [
    # simulate
    ("simulate --strategist nosuch", "--strategist"),
    ("simulate --t0 x", "--t0"),
    ("simulate --t0 nan", "--t0"),
    ("simulate --t0 inf", "--t0"),
    ("simulate --t0 200", "--t0"),
    ("simulate --car nosuch", "car = 'nosuch'"),
    ("simulate --car typical --car-set sigma_e=-0.01", "sigma_e = -0.01"),
    ("simulate --car typical --car-set energy_bias=0.3", "energy_bias = 0.3"),
    ("simulate --car typical --car-set nokey=1", "car-set.nokey"),
    ("simulate --car-seed -1", "--car-seed"),
    ("robustness --cars exact+heat_bias=-0.5 --n 2", "heat_bias = -0.5"),
    ("race --car nosuch", "car = 'nosuch'"),
    ("simulate --sc 15", "--sc"),
    ("simulate --sc 0:3", "--sc"),
    ("simulate --sc a:b", "--sc"),
    ("simulate --sc 30:10", "sc_periods[0].laps"),
    ("simulate --sc 40:3", "sc_periods[0].start_lap"),
    ("simulate --sc 5:3 --sc 6:2", "overlaps"),
    ("simulate --track nosuch", NO_TRACK),
    ("simulate --track synthetic_street --strategist aecms", "calibrated_track_fingerprint"),
    ("montecarlo --tracks marrakesh,marrakesh", "--tracks"),
    ("montecarlo --tracks ,", "--tracks"),
    ("montecarlo --tracks marrakesh,nosuch --strategists baseline", NO_TRACK),
    ("montecarlo --tracks marrakesh,synthetic_street", "calibrated_track_fingerprint"),
    ("simulate --track {badtrack}", "laps"),
    ("simulate --track {duptrack}", "duplicate key"),
    ("simulate --track {dir}", "is a folder"),
    ("simulate --json {out}", "--json"),
    ("simulate --json /proc/nosuch/race.json", "--json"),
    ("simulate --strategist aecms --params /nonexistent.yaml", "parameter file"),
    ("simulate --strategist aecms --params {badparams}", "s_t"),
    ("simulate --strategist aecms --params {unkparams}", "sc_reserve"),
    ("simulate --strategist aecms --params {dupparams}", "duplicate key"),
    ("simulate --strategist baseline --no-safety-layer", "safety_layer"),
    ("simulate --nosuch-flag", "unrecognized arguments"),
    ("simulate --strategist dp_policy --set-nothing", "unrecognized arguments"),
    # dp
    ("dp --grid 1,2,3 --out {out}", "--grid"),
    ("dp --grid x --out {out}", "--grid"),
    ("dp --grid 1,210,31,7 --out {out}", "--grid"),
    ("dp --grid 21,210,31,seven --out {out}", "--grid"),
    ("dp --grid 100000,100000,1000,100 --out {out}", "memory"),
    ("dp --grid 61,6100,301,31 --out {out}", "--force"),
    ("dp --out {file}", "--out"),
    ("dp --out {setdir}", "result.json there is a folder"),
    ("dp-sweep --out {setdir}", "sweep.csv there is a folder"),
    ("dp --out /proc/nosuch/dp", "--out"),
    ("dp --t0 -40 --out {out}", "--t0"),
    ("dp --sc 35:2 --out {out}", "sc_periods"),
    ("dp --track {duptrack} --out {out}", "duplicate key"),
    ("dp --track {badtrack} --out {out}", "laps"),
    # dp-sweep
    ("dp-sweep --be-points a,b --out {out}", "--be-points"),
    ("dp-sweep --be-points 1 --out {out}", "--be-points"),
    ("dp-sweep --temp-points '' --out {out}", "--temp-points"),
    ("dp-sweep --temp-points 11,-3 --out {out}", "--temp-points"),
    ("dp-sweep --sc 15 --out {out}", "--sc"),
    ("dp-sweep --sc 40:3 --out {out}", "--sc"),
    ("dp-sweep --be-points 1000 --temp-points 10000 --out {out}", "--be-points"),
    ("dp-sweep --out {file}", "--out"),
    ("dp-sweep --t0 abc --out {out}", "--t0"),
    # fit
    ("fit --max-evals 0 --out {out}/t.yaml --report {out}/r.json", "--max-evals"),
    ("fit --max-evals x --out {out}/t.yaml --report {out}/r.json", "--max-evals"),
    ("fit --grid nope --out {out}/t.yaml --report {out}/r.json", "--grid"),
    ("fit --out /proc/nosuch/t.yaml --report {out}/r.json", "--out"),
    ("fit --out {out}/t.yaml --report {out}", "--report"),
    ("fit --grid fine --max-evals 100000 --out {out}/t.yaml --report {out}/r.json", "--force"),
    ("fit --track {badtrack} --out {out}/t.yaml", "laps"),
    # calibrate
    ("calibrate --swarm 0 --out {out}/c.yaml", "--swarm"),
    ("calibrate --swarm x --out {out}/c.yaml", "--swarm"),
    ("calibrate --swarm 2.5 --out {out}/c.yaml", "--swarm"),
    ("calibrate --iters -1 --out {out}/c.yaml", "--iters"),
    ("calibrate --inertia -1 --out {out}/c.yaml", "--inertia"),
    ("calibrate --inertia-damp -0.1 --out {out}/c.yaml", "--inertia-damp"),
    ("calibrate --cognitive -0.5 --out {out}/c.yaml", "--cognitive"),
    ("calibrate --social nan --out {out}/c.yaml", "--social"),
    ("calibrate --vmax-frac 0 --out {out}/c.yaml", "--vmax-frac"),
    ("calibrate --vmax-frac 1.5 --out {out}/c.yaml", "--vmax-frac"),
    ("calibrate --s-t-max 1 --out {out}/c.yaml", "--s-t-max"),
    ("calibrate --s-t-max 0 --out {out}/c.yaml", "--s-t-max"),
    ("calibrate --s-t-max -0.5 --out {out}/c.yaml", "--s-t-max"),
    ("calibrate --chunk 0 --out {out}/c.yaml", "--chunk"),
    ("calibrate --seed -1 --out {out}/c.yaml", "--seed"),
    ("calibrate --out {out}", "--out"),
    ("calibrate --out {out}/c.yaml --checkpoint {out}", "--checkpoint"),
    ("calibrate --out {out}/c.yaml --checkpoint {out}/c.yaml", "--checkpoint"),
    ("calibrate --out {out}/c.yaml --checkpoint {dir}/missing.npz --resume", "--checkpoint"),
    ("calibrate --out {out}/c.yaml --checkpoint {corrupt} --resume", "--checkpoint"),
    ("calibrate --swarm 10000000 --out {out}/c.yaml", "--swarm"),
    ("calibrate --swarm 5000 --iters 1000 --out {out}/c.yaml", "--force"),
    ("calibrate --swarm 3", "--out"),
    ("calibrate --out {out}/c.yaml --track nosuch", NO_TRACK),
    ("calibrate --out {out}/c.yaml --regulations s9", "'s9'"),
    ("calibrate --out {out} --tracks marrakesh --regulations s9", "'s9'"),
    ("calibrate --out {out}/c.yaml --regulations s6 --weighted", "--weighted"),
    # table3 / figures / generalise
    ("table3 --params /nonexistent.yaml --out {out}", "parameter file"),
    ("table3 --params {unkparams} --out {out}", "sc_reserve"),
    ("table3 --params {badparams} --out {out}", "s_t"),
    ("table3 --grid 2 --out {out}", "--grid"),
    ("table3 --out {file}", "--out"),
    ("table3 --track nosuch --out {out}", NO_TRACK),
    ("table3 --grid 41,4100,601,21 --out {out}", "--force"),
    ("figures --t0 99 --out {out}", "--t0"),
    ("figures --out /proc/nosuch/fig", "--out"),
    ("figures --params {dupparams} --out {out}", "duplicate key"),
    ("generalise --n 0 --out {out}", "--n"),
    ("generalise --n x --out {out}", "--n"),
    ("generalise --sc-reserve-laps -1 --out {out}", "--sc-reserve-laps"),
    ("generalise --seed x --out {out}", "--seed"),
    ("generalise --n 100000 --grid fine --out {out}", "--force"),
    ("generalise --out {file}", "--out"),
    # montecarlo
    ("montecarlo --n 0 --out {out}", "--n"),
    ("montecarlo --workers 0 --out {out}", "--workers"),
    ("montecarlo --strategists nosuch --out {out}", "--strategists"),
    ("montecarlo --strategists , --out {out}", "--strategists"),
    ("montecarlo --strategists sdp,sdp --out {out}", "--strategists"),
    ("montecarlo --set sdp.nosuch=1 --out {out}", "sdp.nosuch"),
    ("montecarlo --set nosuch --out {out}", "--set"),
    ("montecarlo --set aecms.safety_layer=maybe --out {out}", "aecms.safety_layer"),
    ("montecarlo --set sdp.penalty_s=-5 --out {out}", "sdp.penalty_s"),
    ("montecarlo --set sdp.energy_bias_prior_sd=0 --out {out}", "sdp.energy_bias_prior_sd"),
    ("montecarlo --set dp_policy.reserve_sc_laps=abc --out {out}", "dp_policy.reserve_sc_laps"),
    ("montecarlo --set baseline.x=1 --out {out}", "--set"),
    ("montecarlo --set sdp.penalty_s=[ --out {out}", "--set"),
    ("montecarlo --set dp_policy.grid=100000,100000,1000,100 --out {out}", "dp_policy.grid"),
    ("montecarlo --set sdp.grid=3,3 --out {out}", "sdp.grid"),
    ("montecarlo --grid bad --out {out}", "--grid"),
    ("montecarlo --sc-law nosuch --out {out}", "--sc-law = 'nosuch': expected one of mc"),
    ("montecarlo --out {file}", "--out"),
    ("montecarlo --n 100000 --grid fine --out {out}", "--force"),
    ("montecarlo --params {badparams} --out {out}", "s_t"),
    # bench and the top level
    ("bench --repeats 0", "--repeats"),
    ("bench --only nosuch", "--only"),
    ("bench --json {out}", "--json"),
    ("bench --track nosuch", NO_TRACK),
    # the commands that start a graph or read a recording, refused before either
    ("race --track nosuch --record {out}/r.mcap --json {out}/r.json", NO_TRACK),
    ("race --sc-law nosuch --record {out}/r.mcap --json {out}/r.json",
     "sc_law = 'nosuch': expected one of mc, long_late"),
    ("race --sc 5:3 --sc-law long_late --record {out}/r.mcap --json {out}/r.json",
     "random_sc / sc_law, not both"),
    ("race --car name=c1,sc_law=nosuch --record {out}/r.mcap --json {out}/r.json",
     "car c1: sc_law = 'nosuch'"),
    ("replay {out}/nosuch.mcap --out {out}/rp", "no such file or bag directory"),
    ("regulations --presets s9 --out {out}", "--presets 's9': expected names from paper, s6"),
    ("sdp-frontier --track nosuch --out {out}", NO_TRACK),
    ("sdp-frontier --sc-laws mc,nosuch --out {out}", "--sc-laws"),
    ("sdp-frontier --point max_sc_laps --out {out}", "--point"),
    ("sdp-frontier --point max_sc_laps=11 --out {out}", "sdp.max_sc_laps"),
    ("sdp-frontier --point nosuch=1 --out {out}", "sdp.nosuch"),
    ("robustness --track nosuch --out {out}", NO_TRACK),
    ("nosuch", "invalid choice"),
    ("", "<command>"),
]


@pytest.mark.parametrize(("argv", "field"), CLI_CASES, ids=[c[0] or "(none)" for c in CLI_CASES])
def test_cli_refuses_bad_input(argv, field, files, capsys):
    before = snapshot(files["out"])
    import shlex

    rc = main(shlex.split(argv.format(**files)))
    out, err = capsys.readouterr()
    assert rc == 2, err
    assert field in err, err
    assert "Traceback" not in out + err
    assert "unexpected error" not in err
    assert snapshot(files["out"]) == before


# -- file loaders: the shipped track, one field broken at a time ------------------------------
def _set(path: str, value):
    def mutate(d):
        *parents, last = path.split(".")
        for p in parents:
            d = d[p]
        if value is KeyError:
            del d[last]
        else:
            d[last] = value
    return mutate


TRACK_CASES = [
    ("laps", 0, "laps"), ("laps", "x", "laps"), ("laps", 1.5, "laps"), ("laps", True, "laps"),
    ("laps", 501, "laps"), ("battery_kwh", -1.0, "battery_kwh"), ("source", [1], "source"),
    ("battery_kwh", float("nan"), "battery_kwh"), ("name", 5, "name"), ("name", "", "name"),
    ("lapz", 35, "lapz"), ("attack_mode.boost", 1, "attack_mode.boost"),
    ("safety_car.speed", 1, "safety_car.speed"), ("safety_car", KeyError, "safety_car"),
    ("attack_mode", [1, 2], "attack_mode"), ("be_lap_kwh_range", [2.0, 1.2], "be_lap_kwh_range"),
    ("be_lap_kwh_range", [1.2], "be_lap_kwh_range"),
    ("lap_time_table.lap_time_s", [[80.0, 81.0]], "lap_time_table.lap_time_s"),
    ("lap_time_table.thermal_mode", [0.0, 0.0], "lap_time_table.thermal_mode"),
    ("thermal_base", 0.0, "thermal_base"), ("temp_rise_c_per_lap", "hot", "temp_rise_c_per_lap"),
    ("safety_car.max_cooling_below_t0_c", -1.0, "safety_car.max_cooling_below_t0_c"),
    ("attack_mode.min_laps", 3, "attack_mode.min_laps"),
    ("safety_car.weight_before", 0.0, "safety_car.weight_before"),
]


@pytest.mark.parametrize(("path", "value", "field"), TRACK_CASES,
                         ids=[f"{c[0]}={c[1]!r}" for c in TRACK_CASES])
def test_track_loader_names_the_field(path, value, field, tmp_path):
    d = _track_dict()
    _set(path, value)(d)
    f = tmp_path / "t.yaml"
    f.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match=field.replace(".", r"\.").replace("[", r"\[")):
        load_track(f)


RAW_YAML_CASES = [
    ("name: a\nname: b\n", "duplicate key 'name'"),
    ("a:\n  b: 1\n  b: 2\n", "duplicate key 'b'"),
    ("name: x\nlaps: [1, 2\n", "malformed YAML"),
    ("", "expected a mapping"),
    ("- 1\n- 2\n", "expected a mapping"),
]


@pytest.mark.parametrize(("text", "message"), RAW_YAML_CASES)
def test_track_file_text_refused(text, message, tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_track(f)


def test_read_yaml_refuses_binary_and_folders(tmp_path):
    (tmp_path / "b.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not a text file"):
        read_yaml(tmp_path / "b.yaml", "track file")
    with pytest.raises(ConfigError, match="is a folder"):
        read_yaml(tmp_path, "track file")


PARAM_CASES = [
    ("s_soc", [0.5] * 124, "s_soc"), ("s_soc", [1.0] * 125, "s_soc"),
    ("s_t", [-0.1] * 125, "s_t"), ("s_t", "0.5", "s_t"),
    ("soc_breakpoints", [1.0, 0.75, 0.5, 0.25, 0.0], "soc_breakpoints"),
    ("temp_breakpoints_c", KeyError, "temp_breakpoints_c"),
    ("lap_breakpoints", [1.0, 9.0, float("inf"), 27.0, 35.0], "lap_breakpoints"),
    ("safety_layer", "yes", "safety_layer"), ("candidate_be_points", 1, "candidate_be_points"),
    ("candidate_tm_points", 2.5, "candidate_tm_points"),
    ("safety_sc_reserve_laps", -1, "safety_sc_reserve_laps"),
    ("calibrated_track", 5, "calibrated_track"), ("nosuch_key", 1, "nosuch_key"),
    ("calibrated_regulations", 6, "calibrated_regulations"),
    ("calibrated_regulations_fingerprint", [1], "calibrated_regulations_fingerprint"),
]


@pytest.mark.parametrize(("key", "value", "field"), PARAM_CASES,
                         ids=[f"{c[0]}={str(c[1])[:12]}" for c in PARAM_CASES])
def test_params_loader_names_the_field(key, value, field, tmp_path):
    d = _params_dict()
    _set(f"/**/aecms_strategist.ros__parameters.{key}", value)(
        {"/**/aecms_strategist": d["/**/aecms_strategist"]})
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match=field):
        load_params(f)


def test_params_file_structure_refused(tmp_path):
    f = tmp_path / "p.yaml"
    for text, message in (("[1, 2]\n", "expected a mapping"),
                          ("other_node: {ros__parameters: {}}\n", "ros__parameters: missing"),
                          ("/**/aecms_strategist: {ros__parameters: {s_t: 1, s_t: 2}}\n",
                           "duplicate key 's_t'")):
        f.write_text(text)
        with pytest.raises(ConfigError, match=message):
            load_params(f)


# -- node parameters: the validators the strategist nodes call --------------------------------
NODE_PARAM_CASES = [
    ("aecms", {"safety_layer": "yes"}, "aecms.safety_layer"),
    ("aecms", {"candidate_be_points": 1}, "aecms.candidate_be_points"),
    ("aecms", {"nosuch": 1}, "aecms.nosuch"),
    ("dp_policy", {"t_ref_c": 500.0}, "dp_policy.t_ref_c"),
    ("dp_policy", {"refine": 0}, "dp_policy.refine"),
    ("dp_policy", {"reserve_sc_laps": -1.0}, "dp_policy.reserve_sc_laps"),
    ("sdp", {"penalty_s": float("nan")}, "sdp.penalty_s"),
    ("sdp", {"reserve_kwh": "lots"}, "sdp.reserve_kwh"),
    ("baseline", {"anything": 1}, "baseline.anything"),
    ("baseline", {"heat_bias_prior_sd": -0.1}, "baseline.heat_bias_prior_sd"),
    ("aecms", {"energy_bias_prior_sd": "sure"}, "aecms.energy_bias_prior_sd"),
    ("nosuch", {}, "strategy"),
]


@pytest.mark.parametrize(("name", "options", "field"), NODE_PARAM_CASES,
                         ids=[f"{c[0]}:{next(iter(c[1]), '')}" for c in NODE_PARAM_CASES])
def test_node_parameters_refused(name, options, field):
    with pytest.raises(ConfigError, match=field):
        registry.builder(name).validate(options)


def test_aecms_node_table_parameters_refused():
    good = _params_dict()["/**/aecms_strategist"]["ros__parameters"]
    tables_from_parameters(good)
    for key, value in (("s_soc", [0.5] * 3), ("lap_breakpoints", [1.0]), ("s_t", None)):
        bad = dict(good, **{key: value})
        with pytest.raises(ConfigError, match=key):
            tables_from_parameters(bad)
    with pytest.raises(ConfigError, match="candidate_tm_points"):
        options_from_parameters(dict(good, candidate_tm_points="31"))


# -- model inputs and states ------------------------------------------------------------------
@pytest.mark.parametrize(("scen", "field"), [
    (Scenario("30", ()), "t0_c"), (Scenario(-31.0, ()), "t0_c"),
    (Scenario(30.0, ((34, 3),)), "sc_periods[0].laps"),
    (Scenario(30.0, ((0, 3),)), "sc_periods[0].start_lap"),
    (Scenario(30.0, ((5, 0),)), "sc_periods[0].laps")])
def test_scenario_refused(scen, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace(".", r"\.")):
        scen.validate(35)


@pytest.mark.parametrize(("field", "value"), [
    ("swarm", 0), ("iters", 0), ("chunk", 0), ("inertia", -1.0), ("cognitive", -1.0),
    ("social", float("inf")), ("vmax_frac", 0.0), ("vmax_frac", 2.0), ("swarm", 2.5)])
def test_pso_config_refused(field, value):
    with pytest.raises(ConfigError, match=field):
        PsoConfig(**{field: value}).validate()


def test_every_subcommand_has_a_bad_input_case():
    """A subcommand added without a case here fails (the cases are what this file checks)."""
    from fe_strategy_ros.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    covered = {argv.split()[0] for argv, _field in CLI_CASES if argv}
    assert set(sub.choices) - covered == set()
