"""fe_strategy_ros.nodes.rosenv: environment for node subprocesses (no ROS needed)."""

import os
import random
import sys

import pytest

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes.rosenv import (
    DOMAIN_ID_MAX,
    DOMAIN_ID_MIN,
    check_user_env,
    claim_free_domain,
    claim_root,
    default_loopback,
    fresh_domain_id,
    loopback_profile,
    race_env,
    ros_env,
)

PROFILE = "FASTRTPS_DEFAULT_PROFILES_FILE"


def test_defaults_from_empty_base():
    env = ros_env(base={})
    # no DDS settings of the user's: the loopback profile does discovery and transports
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert env[PROFILE] == str(loopback_profile()) and loopback_profile().is_file()
    text = loopback_profile().read_text()
    assert "<address>127.0.0.1</address>" in text and "<type>SHM</type>" in text
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in text
    assert DOMAIN_ID_MIN <= int(env["ROS_DOMAIN_ID"]) <= DOMAIN_ID_MAX
    assert os.path.isdir(env["ROS_LOG_DIR"])
    assert env["AMENT_PREFIX_PATH"].split(os.pathsep)[0] == sys.prefix
    assert env["PYTHONUNBUFFERED"] == "1"
    assert ros_env(base={}) == env  # stable within one process


def test_explicit_arg_beats_env_and_base_is_copied():
    base = {"ROS_DOMAIN_ID": "7", "ROS_LOG_DIR": "/x", "AMENT_PREFIX_PATH": f"/a:{sys.prefix}"}
    env = ros_env(42, base=base)
    assert env["ROS_DOMAIN_ID"] == "42"
    assert env["ROS_LOG_DIR"] == "/x"
    assert env["AMENT_PREFIX_PATH"] == f"/a:{sys.prefix}"  # a sourced overlay stays first
    assert ros_env(base={"AMENT_PREFIX_PATH": "/ws"})["AMENT_PREFIX_PATH"] == f"/ws:{sys.prefix}"
    assert base["ROS_DOMAIN_ID"] == "7"
    assert ros_env(base=base)["ROS_DOMAIN_ID"] == "7"


def test_default_base_is_os_environ_and_the_users_range_is_kept(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "55")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    monkeypatch.setenv("ROS_STATIC_PEERS", "192.0.2.7")
    env = ros_env()
    assert env["ROS_DOMAIN_ID"] == "55"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert env["ROS_STATIC_PEERS"] == "192.0.2.7"
    assert PROFILE not in env  # the user's network settings win over the loopback profile


@pytest.mark.parametrize("setting", [
    {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"},
    {"ROS_STATIC_PEERS": "10.0.0.2"}, {"ROS_LOCALHOST_ONLY": "1"},
    {PROFILE: "/my/profile.xml"}, {"FASTDDS_DEFAULT_PROFILES_FILE": "/my/p.xml"},
    {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}, {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
])
def test_users_own_dds_settings_win_over_the_loopback_profile(setting):
    env = ros_env(base=dict(setting))
    assert env.get(PROFILE) == setting.get(PROFILE)
    for key, value in setting.items():
        assert env[key] == value
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] != "SYSTEM_DEFAULT"


@pytest.mark.parametrize("name, value, shown", [
    ("ROS_AUTOMATIC_DISCOVERY_RANGE", "localhost", "'localhost'"),
    ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN", "'LAN'"),
    ("ROS_STATIC_PEERS", "not a host!", "'not a host!'"),
    ("ROS_STATIC_PEERS", "10.0.0.1;;10.0.0.2", "entry 1 '' is empty"),
    ("ROS_STATIC_PEERS", "999.1.1.1", "'999.1.1.1'"),
    ("ROS_STATIC_PEERS", "a" * 300, "300 characters"),
    ("ROS_STATIC_PEERS", "host\x1b[31m", "\\x1b"),
])
def test_garbage_discovery_variables_are_refused_naming_the_variable(name, value, shown):
    with pytest.raises(ValueError, match=name) as err:
        race_env(base={name: value})
    assert shown in str(err.value)
    with pytest.raises(ValueError, match=name):
        ros_env(base={name: value})


@pytest.mark.parametrize("name, value", [("ROS_STATIC_PEERS", "10.0.0.1;;pit wall"),
                                         ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN")])
def test_race_refuses_garbage_discovery_before_any_node(tmp_path, monkeypatch, capsys, name,
                                                        value):
    from fe_strategy_ros.cli.main import main

    monkeypatch.setenv(name, value)
    rc = main(["race", "--strategist", "baseline", "--record", str(tmp_path / "r.mcap"),
               "--logs", str(tmp_path / "logs"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and f"fe-strategy race: error: {name} = {value!r}: " in err, err
    assert "Traceback" not in err and not (tmp_path / "logs").exists()


@pytest.mark.ros
@pytest.mark.parametrize("name, value", [("ROS_STATIC_PEERS", "10.0.0.1;;pit wall"),
                                         ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN")])
def test_a_node_started_by_hand_refuses_garbage_discovery_naming_the_variable(name, value):
    """``ros2 run``-style, a strategist alone: exit 2 with one line (was rcl's traceback)."""
    import subprocess

    env = {**os.environ, name: value}
    proc = subprocess.run([sys.executable, "-m", "fe_strategy_ros.nodes.strategist",
                           "--ros-args", "-p", "strategy:=baseline"], env=env, timeout=60,
                          capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(f"strategist: error: {name} = {value!r}: "), proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) == 1


@pytest.mark.parametrize("peers", ["192.0.2.7", "10.0.0.1;fe80::1", "pit-wall.local; car2",
                                   "localhost"])
def test_good_static_peers_are_taken(peers):
    check_user_env({"ROS_STATIC_PEERS": peers})


def test_a_second_run_on_the_same_root_and_domain_is_refused():
    with claim_root(17, "/team_a"):
        with pytest.raises(ConfigError, match=r"'/team_a'.*already runs on ROS domain 17"):
            with claim_root(17, "/team_a"):
                pass
        with claim_root(18, "/team_a"), claim_root(17, "/team_b"):  # others are free
            pass
    with claim_root(17, "/team_a"):  # released at the end of the first run
        pass


@pytest.mark.parametrize("bad", [-1, 233])
def test_rejects_out_of_range(bad):
    with pytest.raises(ValueError):
        ros_env(bad, base={})


def test_fresh_domain_id_range_and_seed():
    ids = {fresh_domain_id() for _ in range(200)}
    assert ids <= set(range(DOMAIN_ID_MIN, DOMAIN_ID_MAX + 1))
    assert len(ids) > 1
    assert fresh_domain_id(random.Random(3)) == fresh_domain_id(random.Random(3))


def test_default_loopback_only_when_unset():
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    assert default_loopback(env) is None and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    env = {}
    assert "loopback only" in default_loopback(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT" and PROFILE in env
    env = {PROFILE: "/my.xml"}
    assert "LOCALHOST" in default_loopback(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env[PROFILE] == "/my.xml"
    env = {"ROS_LOCALHOST_ONLY": "1"}
    assert default_loopback(env) is None and "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env


def test_race_env_uses_the_users_domain_or_claims_a_free_one_and_says_so():
    env, claim, notes = race_env(base={"ROS_DOMAIN_ID": "17",
                                       "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert env["ROS_DOMAIN_ID"] == "17" and claim is None and notes == []
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    env, claim, notes = race_env(base={})
    try:
        d = int(env["ROS_DOMAIN_ID"])
        assert claim.domain_id == d and f"free domain {d}" in notes[0]
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT" and "LOCALHOST" in notes[1]
        assert "loopback only" in notes[2] and env[PROFILE] == str(loopback_profile())
        # a held domain is not handed out again while its claim lives
        others = [claim_free_domain(random.Random(i)) for i in range(5)]
        assert d not in {o.domain_id for o in others}
        for o in others:
            o.release()
    finally:
        claim.release()


def test_bad_user_domain_is_refused_naming_the_variable():
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID"):
        ros_env(base={"ROS_DOMAIN_ID": "car23"})
