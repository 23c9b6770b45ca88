"""The launcher's configuration, without starting anything: validation, params, --car, layout."""

import argparse

import pytest
import yaml

from fe_strategy_ros.cli.race_cars import parse_car
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes.launch_config import (
    DEFAULT_STRATEGIST,
    CarConfig,
    RaceConfig,
    params_document,
    validate,
)
from fe_strategy_ros.nodes.launcher import _NoAliases
from fe_strategy_ros.nodes.race_layout import layout_for, layout_path


@pytest.mark.parametrize(("over", "field"), [
    ({"track": "no_such_track"}, "track"),
    ({"pacing": "warp"}, "pacing"),
    ({"time_scale": 0.0}, "time_scale"),
    ({"time_scale": float("nan")}, "time_scale"),
    ({"timeout_s": -1.0}, "timeout_s"),
    ({"strategist": "nosuch"}, "strategist"),
    ({"t0_c": 95.0}, "t0_c"),
    ({"sc_periods": [(40, 3)]}, "sc_periods[0].start_lap"),
    ({"sc_periods": [(5, 3), (6, 2)]}, "overlaps"),
    ({"sc_periods": [(5, 3)], "random_sc": True}, "random_sc"),
    ({"sc_periods": [(5, 3)], "sc_law": "long_late"}, "random_sc / sc_law"),
    ({"sc_law": "chaos"}, "sc_law = 'chaos': expected one of mc, long_late"),
    ({"seed": -3}, "seed"),
    ({"fallback_policy": "yolo"}, "fallback_policy"),
    ({"command_timeout_s": 0.0}, "command_timeout_s"),
    ({"namespace": "9car"}, "name"),
    ({"root": "a b"}, "root"),
    ({"domain_id": 500}, "ROS_DOMAIN_ID"),
    ({"strategist_params": "/nonexistent/tables.yaml"}, "cannot read"),
    ({"cars": [CarConfig(name="c1"), CarConfig(name="c1")]}, "unique"),
    ({"cars": [CarConfig(name="c1"), CarConfig(name="")]}, "needs a name"),
    ({"cars": [CarConfig(name="c1", t0_c=-40.0)]}, "car c1: t0_c"),
], ids=lambda x: str(x)[:40])
def test_bad_config_is_refused_naming_the_field(tmp_path, over, field):
    cfg = RaceConfig(record=tmp_path / "r.mcap", **over)
    with pytest.raises((ConfigError, ValueError), match=field.replace("[", r"\[")):
        validate(cfg)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_sc_law_draws_the_random_sc_and_the_params_file_random_sc_is_kept(tmp_path):
    """--sc-law implies --random-sc; without either, the params file's random_sc stands
    (given SC periods turn it off)."""
    def plant(tmp, **over):
        return validate(RaceConfig(record=tmp_path / "r.mcap", race_params=tmp, **over))[2][
            0].plant_params

    shipped = plant(None, sc_law="long_late")
    assert shipped["random_sc"] is True and shipped["sc_law"] == "long_late"
    assert plant(None)["random_sc"] is False and plant(None)["sc_law"] == "mc"
    own = tmp_path / "race_params.yaml"
    own.write_text("/**/plant_simulator:\n  ros__parameters:\n    random_sc: true\n"
                   "    sc_law: long_late\n")
    assert (plant(own)["random_sc"], plant(own)["sc_law"]) == (True, "long_late")
    assert plant(own, sc_periods=[(5, 3)])["random_sc"] is False
    own.write_text("/**/plant_simulator:\n  ros__parameters:\n    sc_law: nope\n")
    with pytest.raises(ConfigError, match="sc_law = 'nope'"):
        plant(own)
    assert parse_car("name=c1,sc_law=long_late") == {"name": "c1", "sc_law": "long_late"}


def test_unwritable_outputs_are_refused(tmp_path):
    (tmp_path / "x.mcap").mkdir()
    with pytest.raises(ConfigError, match="record"):  # a folder where a file is expected
        validate(RaceConfig(record=tmp_path / "x.mcap"))
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="logs"):
        validate(RaceConfig(record=tmp_path / "r.mcap", logs_dir=tmp_path / "f"))


def test_params_document_keys_every_node_by_its_full_name_without_yaml_aliases(tmp_path):
    cfg = RaceConfig(cars=[CarConfig(name="car23", strategist="aecms", t0_c=26.0,
                                     sc_periods=[(15, 3)]),
                           CarConfig(name="car24", strategist="aecms")],
                     record=tmp_path / "r.mcap", race_id="abc123")
    _track, track_file, plans = validate(cfg)
    results = {p.car.name: tmp_path / f"{p.car.name}.json" for p in plans}
    doc = params_document(cfg, plans, track_file, tmp_path / "tmp.mcap", results)
    assert set(doc) == {"/fe_abc123/mcap_recorder", "/fe_abc123/car23/plant_simulator",
                        "/fe_abc123/car23/aecms_strategist", "/fe_abc123/car24/plant_simulator",
                        "/fe_abc123/car24/aecms_strategist"}
    rec = doc["/fe_abc123/mcap_recorder"]["ros__parameters"]
    assert rec["namespaces"] == ["car23", "car24"] and rec["strip_namespace"]
    assert "car_profiles" not in rec and "car_profile" not in rec  # the model's cars
    plant = doc["/fe_abc123/car23/plant_simulator"]["ros__parameters"]
    assert plant["t0_c"] == 26.0 and plant["sc_periods"] == [15, 3]
    assert plant["result_file"] == str(results["car23"])
    assert doc["/fe_abc123/car24/plant_simulator"]["ros__parameters"]["t0_c"] == 30.0
    text = yaml.dump(doc, Dumper=_NoAliases)  # both cars share the shipped tables
    assert "&id" not in text and "*id" not in text
    assert len(doc["/fe_abc123/car24/aecms_strategist"]["ros__parameters"]["s_soc"]) == 125


def test_a_teams_real_cars_go_to_the_recorder_per_namespace(tmp_path):
    """Each team car with a profile (overrides or not, as for one car) is recorded under its
    namespace with its resolved profile and its seed; the bag metadata keys are
    <namespace>/car_profile, /car_profile_json, /car_seed."""
    from fe_strategy_ros.core.car import load_profile, profile_from_json
    from fe_strategy_ros.nodes.mcap_recorder import team_cars

    cfg = RaceConfig(cars=[CarConfig(name="car23", car_profile="typical", seed=11),
                           CarConfig(name="car24"),
                           CarConfig(name="car25", car_profile="typical",
                                     car_set=["sigma_e=0.02"])],
                     record=tmp_path / "r.mcap", race_id="abc123")
    _track, track_file, plans = validate(cfg)
    results = {p.car.name: tmp_path / f"{p.car.name}.json" for p in plans}
    rec = params_document(cfg, plans, track_file, tmp_path / "tmp.mcap",
                          results)["/fe_abc123/mcap_recorder"]["ros__parameters"]
    assert (rec["car_profiles"], rec["car_seeds"]) == (["typical", "", "typical+custom"],
                                                        [11, 0, 0])
    jsons = rec["car_profiles_json"]
    assert jsons[1] == "" and profile_from_json(jsons[0], "x") == load_profile("typical")
    assert profile_from_json(jsons[2], "x") == load_profile("typical", ["sigma_e=0.02"])
    meta = team_cars(rec["namespaces"], rec["car_profiles"], rec["car_seeds"], jsons)
    assert meta == {"car23/car_profile": "typical", "car23/car_profile_json": jsons[0],
                    "car23/car_seed": "11", "car25/car_profile": "typical+custom",
                    "car25/car_profile_json": jsons[2], "car25/car_seed": "0"}
    with pytest.raises(ConfigError, match="car_profiles"):
        team_cars(["car23", "car24"], ["typical"], [11])


@pytest.mark.parametrize(("car", "car_set", "name"), [
    ("typical", None, "typical"),
    ("typical", ["sigma_e=0.02"], "typical+custom"),
    (None, ["energy_bias=0.02"], "exact+custom"),
    ("YAML", None, "my_car"),
    ("YAML", ["sigma_t_s=1.5"], "my_car+custom"),
    ("TYPICAL_COPY", None, "typical"),
    ("TYPICAL_EDIT", None, "typical+custom"),
])
def test_the_recorder_records_the_resolved_car_however_it_was_given(tmp_path, car, car_set,
                                                                    name):
    """A shipped profile, --car-set overrides, a YAML path: the recorder gets the car as data
    (the resolved profile, overrides applied, and the plant's seed), never a path; its name
    is the shipped profile's only when the car is that profile as shipped."""
    from fe_strategy_ros.core.car import load_profile, profile_from_json

    if car == "YAML":
        car = tmp_path / "cars" / "my_car.yaml"
        car.parent.mkdir()
        car.write_text("name: my_car\nsigma_e: 0.015\nenergy_bias: [0.01, 0.02]\n")
        car = str(car)
    elif car and car.startswith("TYPICAL_"):  # a YAML named typical: so named if it is it
        from fe_strategy_ros.core.car import cars_dir

        text = (cars_dir() / "typical.yaml").read_text()
        path = tmp_path / "typical_copy.yaml"
        path.write_text(text if car == "TYPICAL_COPY" else
                        text.replace("sigma_e: 0.01", "sigma_e: 0.011"))
        car = str(path)
    cfg = RaceConfig(car_profile=car, car_set=car_set, seed=7, record=tmp_path / "r.mcap",
                     race_id="abc123")
    _track, track_file, plans = validate(cfg)
    doc = params_document(cfg, plans, track_file, tmp_path / "tmp.mcap",
                          {"": tmp_path / "r.json"})
    rec = doc["/fe_abc123/mcap_recorder"]["ros__parameters"]
    want = load_profile(car or "exact", car_set)
    assert (rec["car_profile"], rec["car_seed"]) == (name, 7)
    assert profile_from_json(rec["car_profile_json"], "x") == want
    assert str(tmp_path) not in rec["car_profile_json"]  # the car as data, not a path
    plant = doc["/fe_abc123/plant_simulator"]["ros__parameters"]
    assert plant["seed"] == rec["car_seed"]  # the seed the plant draws that car with


def test_the_default_strategist_is_the_sdp_and_aecms_only_when_named(tmp_path):
    """``race`` and the launcher without a strategist run the SDP in its DP node (one car, a
    team, ``--car name=...``); A-ECMS, with the shipped tables as parameters, when named."""
    from fe_strategy_ros.cli.main import build_parser
    from fe_strategy_ros.cli.race import config_from_args

    assert DEFAULT_STRATEGIST == "sdp"
    assert RaceConfig().strategist == CarConfig().strategist == DEFAULT_STRATEGIST

    def plans(*argv):
        args = build_parser().parse_args(["race", *argv, "--record", str(tmp_path / "r.mcap")])
        return {p.car.name: (p.strategist_node[0], p.strategist_params.get("strategy"))
                for p in validate(config_from_args(args))[2]}

    sdp = ("dp_policy_strategist", "sdp")
    assert build_parser().parse_args(["race"]).strategist == "sdp"
    assert plans() == {"": sdp} and plans("--cars", "2") == {"car1": sdp, "car2": sdp}
    team = plans("--car", "name=car23", "--car", "name=car24,strategist=aecms")
    assert team == {"car23": sdp, "car24": ("aecms_strategist", None)}
    aecms = validate(RaceConfig(strategist="aecms", record=tmp_path / "r.mcap"))[2][0]
    assert len(aecms.strategist_params["s_soc"]) == 125  # the shipped tables
    assert "s_soc" not in validate(RaceConfig(record=tmp_path / "r.mcap"))[2][0].strategist_params
    assert list(tmp_path.iterdir()) == []


def test_root_namespace_rules():
    assert RaceConfig(race_id="ab12").root_ns == "/fe_ab12"
    assert RaceConfig(root="/").root_ns == "" and RaceConfig(root="pit").root_ns == "/pit"
    assert RaceConfig(race_id="x").race_id != RaceConfig().race_id


def test_parse_car_spec():
    assert parse_car("name=car23,strategist=sdp,t0=26,sc=15:3+25:2") == {
        "name": "car23", "strategist": "sdp", "t0_c": 26.0, "sc_periods": [(15, 3), (25, 2)]}
    for bad in ("nme=car23", "t0=hot", "sc=15", "name,t0=26"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_car(bad)
    # a bare word is the real car's profile (race --car typical), not a car of a team
    assert parse_car("typical") == {"car_profile": "typical", "_profile_only": True}


def test_layout_for_two_cars_has_every_panel_per_car():
    base = layout_for([""])
    two = layout_for(["car23", "car24"])
    n_car_panels = sum(1 for k in base["configById"] if not k.startswith("Diagnostic"))
    assert len(two["configById"]) == 2 * n_car_panels + 1
    assert two["configById"]["Plot!soc_car24"]["paths"][0]["value"] == "/car24/car_state.soc"
    assert two["configById"]["DiagnosticSummary!health"]["topicToRender"] == "/diagnostics"

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(
            node["second"])
    assert sorted(leaves(two["layout"])) == sorted(two["configById"])
    assert layout_path("out/team.mcap").name == "team.foxglove.json"


def test_a_foreign_diagnostics_publisher_is_reported_but_compromises_no_race(tmp_path):
    """The launcher's reading of the nodes' logs: a foreign publisher on a race topic or the
    clock compromises the race; one on /diagnostics (kept off the race's diagnostics) is
    reported apart, the race standing."""
    from fe_strategy_ros.nodes.launcher import compromised

    logs = {}
    for who, lines in {"mcap_recorder": ["/R/fake on /R/diagnostics", "/R/x on /R/clock"],
                       "plant_simulator": ["/R/y on /R/strategy_command"]}.items():
        logs[who] = tmp_path / f"{who}.log"
        logs[who].write_text("".join(f"[ERROR] foreign publisher: {line} (gid 01) is ...\n"
                                     for line in lines))
    assert compromised(logs) == ["/R/x published on /R/clock (seen by mcap_recorder)",
                                 "/R/y published on /R/strategy_command (seen by "
                                 "plant_simulator)"]
    assert compromised(logs, reported_only=True) == [
        "/R/fake published on /R/diagnostics (seen by mcap_recorder)"]
