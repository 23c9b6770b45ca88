# Parameters of the race graph, one file for all nodes (--ros-args --params-file).
# Keys `/**/<node>` bind the node under any namespace (`-r __ns:=/car23` works).
# `fe-strategy race` merges its CLI flags and the strategist's tables file (A-ECMS:
# config/aecms_marrakesh.yaml) into a copy keyed by each node's full name.
# This file is the one home of the defaults it lists: the nodes declare them from here, the
# launcher and `--help` read them. Not here: track_file (default core.resources.DEFAULT_TRACK,
# marrakesh; a name in config/tracks/ or a path) and the strategists' options (their defaults
# are their builders': fe-strategy simulate --help, strategies/).
# Write doubles as 1.0, not 1.
/**/plant_simulator:
  ros__parameters:
    t0_c: 30.0                     # battery temperature at the start [C]
    sc_periods: []                 # flat [start_lap, laps, ...]; empty = no safety car
    random_sc: false               # draw the SC periods from the random model (seed)
    sc_law: mc                     # random_sc's SC law: mc (the Monte Carlo's) | long_late
    seed: 0
    pacing: lockstep               # lockstep | timed
    time_scale: 50.0               # timed: sim seconds per wall second
    clock_period_s: 0.02           # timed: /clock period [s, wall]
    command_timeout_s: 2.0         # wait this long for a lap's command, then fallback [s]
    startup_timeout_s: 30.0        # wait this long for the first command [s]
    fallback_policy: baseline      # baseline (even spread) | safe (BE min, TM max, AM 0)
    min_subscribers: 0             # car_state subscribers before lap 1; launcher: 2
    min_safety_car_subscribers: 0  # safety_car subscribers before lap 1; launcher: 1
    republish_period_s: 0.5        # grid state republished until the first command [s]
/**/aecms_strategist:
  ros__parameters:
    safety_layer: true             # a setting: the option's default is the tables file's
    min_command_subscribers: 1     # the launcher sets 2 (plant + recorder)
    # s_soc, s_t, soc_breakpoints, temp_breakpoints_c, lap_breakpoints: from
    # config/aecms_marrakesh.yaml (fe-strategy race --params FILE)
/**/strategist:                        # the generic node (--strategist baseline, ...)
  ros__parameters:
    strategy: baseline
    min_command_subscribers: 1
/**/dp_policy_strategist:              # --strategist dp_policy | sdp
  ros__parameters:
    strategy: dp_policy            # dp_policy | sdp
    min_command_subscribers: 1
/**/mcap_recorder:
  ros__parameters:
    output: out/race.mcap
    # topics: the node's default, every graph topic but /clock (nodes/mcap_recorder.py)
    record_clock: false            # the launcher sets true for timed pacing
    chunk_size_bytes: 1            # 1 = every message in its own flushed chunk (SIGKILL-safe)
    stop_on_race_result: false     # the launcher sets true
    stop_grace_s: 0.3
