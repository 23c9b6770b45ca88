"""fe_strategy_ros.nodes.rosenv: environment for node subprocesses (no ROS needed)."""

import os
import random
import sys

import pytest

from fe_strategy_ros.nodes.rosenv import DOMAIN_ID_MAX, DOMAIN_ID_MIN, fresh_domain_id, ros_env


def test_defaults_from_empty_base():
    env = ros_env(base={})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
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


def test_default_base_is_os_environ(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "55")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    env = ros_env()
    assert env["ROS_DOMAIN_ID"] == "55"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


@pytest.mark.parametrize("bad", [-1, 233])
def test_rejects_out_of_range(bad):
    with pytest.raises(ValueError):
        ros_env(bad, base={})


def test_fresh_domain_id_range_and_seed():
    ids = {fresh_domain_id() for _ in range(200)}
    assert ids <= set(range(DOMAIN_ID_MIN, DOMAIN_ID_MAX + 1))
    assert len(ids) > 1
    assert fresh_domain_id(random.Random(3)) == fresh_domain_id(random.Random(3))


def test_force_loopback_overrides_a_wider_range(monkeypatch):
    from fe_strategy_ros.nodes.rosenv import force_loopback

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    force_loopback()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE")
    force_loopback()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
