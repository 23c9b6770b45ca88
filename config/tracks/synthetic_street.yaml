# SYNTHETIC track, not a real circuit.
name: synthetic_street
description: 'SYNTHETIC street circuit: invented numbers, for testing that nothing assumes Marrakesh'
source: 'synthetic: f = 60 + 7.5/BE + 0.09*TM, sampled on a coarse grid'
laps: 30
battery_kwh: 52.0
battery_temp_max_c: 58.0
temp_rise_c_per_lap: 1.05
thermal_base: 0.95
be_lap_kwh_range: [1.2, 2.2]
thermal_mode_range: [0.0, 3.0]
attack_mode: {soc_mult: 1.079, temp_mult: 1.023, time_mult: 0.983, max_activations: 2, max_laps: 2, min_laps: 1,
  first_lap: 4}
safety_car: {lap_time_s: 95.0, cooling_c_per_lap: 0.8, drive_energy_kwh_per_lap: 0.23, deduction_kwh_per_min: 1.0,
  weight_before: 0.98}
lap_time_table:
  be_lap_kwh: [1.2, 1.4, 1.6, 1.8, 2.0, 2.2]
  thermal_mode: [0.0, 1.0, 2.0, 3.0]
  lap_time_s:
  - [66.25, 66.34, 66.43, 66.52]
  - [65.3571, 65.4471, 65.5371, 65.6271]
  - [64.6875, 64.7775, 64.8675, 64.9575]
  - [64.1667, 64.2567, 64.3467, 64.4367]
  - [63.75, 63.84, 63.93, 64.02]
  - [63.4091, 63.4991, 63.5891, 63.6791]
