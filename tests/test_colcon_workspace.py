"""The repo as a ROS 2 workspace: colcon finds both packages and builds them (no
--symlink-install), and a race runs from ``install/`` alone, from a folder outside the checkout,
with the installed executables (``lib/fe_strategy_ros/``) and the installed config
(``share/fe_strategy_ros/``).

Building ``fe_strategy_msgs`` (rosidl generation and C compiles) takes 20-110 s on the shared
2-core machine, so by default the workspace builds ``fe_strategy_ros`` only, against the
``fe_strategy_msgs`` that ``tools/dev.sh setup`` installed into the venv;
``FE_STRATEGY_COLCON_ALL=1`` builds both packages into the workspace (then the probe also finds
the messages in ``install/``).
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io.bag_format import type_hash
from fe_strategy_ros.nodes.rosenv import fresh_domain_id
from fe_strategy_ros.strategies import registry

pytestmark = pytest.mark.ros
REPO = Path(__file__).resolve().parents[1]
BUILD_ALL = os.environ.get("FE_STRATEGY_COLCON_ALL") == "1"
BASE_PATHS = ["src", "src/fe_strategy_ros/msg_defs"]
#: what a clone holds that the packages' builds read (tests/ + pytest.ini: for colcon test)
PACKAGE_FILES = ("package.xml", "setup.py", "setup.cfg", "resource", "config",
                 "fe_strategy_ros", "msg_defs", "tests", "pytest.ini")
NODES = ("plant_simulator", "aecms_strategist", "dp_policy_strategist", "strategist",
         "mcap_recorder", "foxglove_bridge", "fe-strategy")
PROBE = f"""
import json, fe_strategy_ros, fe_strategy_msgs
from fe_strategy_ros.core import resources
print(json.dumps({{"code": fe_strategy_ros.__file__, "msgs": fe_strategy_msgs.__file__,
                   "config": str(resources.config_dir()),
                   "exes": [str(resources.executable(n)) for n in {NODES!r}]}}))
"""


def _env() -> dict:
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.prefix) / "bin"), env.get("PATH", "")])
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.pop("PYTHONPATH", None)
    return env


def _run(cmd, cwd, env, timeout=240) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode}:\n{proc.stdout[-3000:]}\n" \
                                 f"{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """ws/src/fe_strategy_ros = the package files of this checkout, built with colcon."""
    ws = tmp_path_factory.mktemp("colcon") / "ws"
    src = ws / "src" / "fe_strategy_ros"
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
    for name in PACKAGE_FILES:
        item = REPO / name
        if item.is_dir():
            shutil.copytree(item, src / name, ignore=ignore)
        else:
            shutil.copy2(item, src / name)
    env = _env()
    listed = _run(["colcon", "list", "--base-paths", *BASE_PATHS], ws, env).stdout
    assert sorted(line.split()[0] for line in listed.splitlines()) == \
        ["fe_strategy_msgs", "fe_strategy_ros"]
    # without msg_defs in the base paths, fe_strategy_msgs comes from the venv (AMENT_PREFIX_PATH)
    _run(["colcon", "build", "--base-paths", *(BASE_PATHS if BUILD_ALL else ["src"]),
          "--cmake-args", "-DBUILD_TESTING=OFF"], ws, env)
    return ws


def test_race_runs_from_install_alone(workspace, tmp_path):
    install = workspace / "install"
    lib = install / "fe_strategy_ros" / "lib" / "fe_strategy_ros"
    assert sorted(p.name for p in lib.iterdir()) == sorted([*NODES, "fe-race"])
    assert not (install / "fe_strategy_ros" / "bin").exists()
    elsewhere = tmp_path / "pit_wall"  # outside the checkout and the workspace
    elsewhere.mkdir()
    (elsewhere / "probe.py").write_text(PROBE)
    env = _env()
    env["ROS_DOMAIN_ID"] = str(fresh_domain_id())
    script = (f"source {install}/setup.bash && python probe.py && "
              f"{lib}/fe-strategy race --strategist aecms --t0 28 --sc 12:2 --record bags/race "
              f"--json race.json --logs logs --quiet")
    proc = _run(["bash", "-c", script], elsewhere, env)
    probe = json.loads(proc.stdout.splitlines()[0])
    for key in ("code", "msgs", "config") if BUILD_ALL else ("code", "config"):
        assert Path(probe[key]).is_relative_to(install), (key, probe[key])
    assert probe["exes"] == [str(lib / n) for n in NODES]
    params = (elsewhere / "logs" / "race_params.yaml").read_text()
    assert f"{install}/fe_strategy_ros/share/fe_strategy_ros/config/tracks/marrakesh.yaml" \
        in params
    assert str(REPO) not in params

    race = json.loads((elsewhere / "race.json").read_text())
    track = load_track("marrakesh")
    offline = simulate(track, ScenarioBatch.from_scenarios([Scenario(28.0, ((12, 2),))],
                                                           track.laps),
                       registry.make_strategy("aecms", track)).race(0)
    assert abs(race["race_time_s"] - offline["race_time_s"]) <= 1e-9
    np.testing.assert_allclose(race["soc"], offline["soc"], rtol=0, atol=1e-12)
    assert race["fallback_laps"] == [] and race["attack_mode"] == offline["attack_mode"]
    bag = elsewhere / "bags" / "race"
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "race_0.mcap"]
    with Reader(bag) as reader:  # the live recording, QoS as the publishers offered it
        race_topics = [c for c in reader.connections if c.topic != "/diagnostics"]
        assert sum(c.msgcount for c in race_topics) == 2 * (track.laps + 1) + track.laps + 1
        assert {c.topic: c.digest for c in reader.connections} == {
            c.topic: type_hash(c.msgtype) for c in reader.connections}
        for conn in race_topics:  # /diagnostics: volatile, by ROS convention
            assert conn.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"


def test_colcon_test_runs_pytest(workspace):
    env = _env()
    _run(["colcon", "test", "--base-paths", "src", "--packages-select", "fe_strategy_ros",
          "--pytest-args", "tests/test_track_and_scenarios.py"], workspace, env)
    report = _run(["colcon", "test-result", "--all"], workspace, env).stdout
    assert "0 errors, 0 failures" in report
    counts = [int(w) for w in report.split("Summary:")[-1].split() if w.isdigit()]
    assert counts[0] > 0, report  # tests ran (colcon runs 0 tests without a pytest runner)
