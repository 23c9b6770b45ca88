"""``fe-strategy bench`` section for the ROS graph: decision latency and a full race.

- Strategist decision latency inside the node: ``decision_time_s`` of every StrategyCommand
  (CarState callback entry to publish), median and p95 over the laps of the races run here.
  Target: median < 1 ms.
- A full 35-lap lockstep race through the graph (three processes): from starting the first node
  process to the RaceResult being recorded, and to all processes stopped. Target: < 5 s.
"""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path

import numpy as np

from fe_strategy_ros.io.bag import read_mcap_messages
from fe_strategy_ros.nodes.launcher import RaceConfig, run_race

TARGET_DECISION_MEDIAN_S = 1e-3
TARGET_RACE_S = 5.0


def bench_ros(races: int = 3, strategist: str = "aecms") -> dict:
    """Run ``races`` default races (Marrakesh, T0 30 C, no SC) and report the timings. The
    strategist stays A-ECMS, not ``race``'s default: this benchmarks the design card's node
    (its sub-millisecond decision is the target), as the published figures did."""
    decisions: list[float] = []
    to_result, wall, race_time = [], [], None
    errors: list[str] = []
    with tempfile.TemporaryDirectory(prefix="fe_bench_ros_") as tmp:
        for i in range(races):
            rec = Path(tmp) / f"race{i}.mcap"
            out = run_race(RaceConfig(strategist=strategist, record=rec,
                                      logs_dir=Path(tmp) / f"logs{i}"))
            if not out.ok:
                errors += out.errors
                continue
            decisions += [d for d in out.race["decision_time_s"] if d is not None]
            result_t = [t for topic, _m, t in read_mcap_messages(rec)
                        if topic.endswith("race_result")]
            to_result.append((result_t[0] - out.start_ns) / 1e9)
            wall.append(out.wall_s)
            race_time = out.race["race_time_s"]
    if not decisions:
        return {"error": "; ".join(errors) or "no race finished",
                "lines": [f"ROS graph benchmark failed: {'; '.join(errors)}"]}
    med = statistics.median(decisions)
    p95 = float(np.percentile(decisions, 95))
    res_med = statistics.median(to_result)
    report = {
        "strategist": strategist, "races": len(to_result), "decisions": len(decisions),
        "decision_median_s": med, "decision_p95_s": p95, "decision_max_s": max(decisions),
        "decision_target_median_s": TARGET_DECISION_MEDIAN_S,
        "decision_meets_target": med < TARGET_DECISION_MEDIAN_S,
        "race_start_to_result_s": res_med, "race_start_to_result_runs_s": to_result,
        "race_wall_with_shutdown_s": statistics.median(wall),
        "race_target_s": TARGET_RACE_S, "race_meets_target": res_med < TARGET_RACE_S,
        "race_time_s": race_time, "errors": errors,
    }
    report["lines"] = [
        f"{strategist} decision in the node: median {med * 1e3:.3f} ms, p95 {p95 * 1e3:.3f} ms "
        f"over {len(decisions)} laps (target median < 1 ms, "
        f"{'met' if report['decision_meets_target'] else 'MISSED'})",
        f"35-lap lockstep race through the graph, process start to RaceResult: median "
        f"{res_med:.2f} s of {len(to_result)} (target < 5 s, "
        f"{'met' if report['race_meets_target'] else 'MISSED'}); with shutdown "
        f"{report['race_wall_with_shutdown_s']:.2f} s; race time {race_time:.3f} s",
    ]
    return report


if __name__ == "__main__":
    for line in bench_ros()["lines"]:
        print(line)
