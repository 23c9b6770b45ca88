# SYNTHETIC track, not measured data: a Valencia-2021-like stress case.
# Ricardo Tormo, Formula E layout (3.38 km), raced under season-6/7 rules (45 min + 1 lap, 1 kWh per
# full SC/FCY minute deducted at the restart; race 1 of 2021 ran before the Monaco cut-off rule).
# Every number below is INVENTED to make a track where little energy can be saved per lap
# (BE_min 1.55 kWh of ~1.73 kWh average, the paper's Marrakesh has 1.2 of 1.49), so that a
# late deduction cannot be absorbed. The car is the Gen2 model of marrakesh.yaml (same attack mode).
name: valencia_synthetic
description: 'SYNTHETIC Valencia-2021-like circuit: a long, flowing lap with little regeneration'
source: 'synthetic: f = 87.5 + 15/BE + 0.06*TM (invented); BE_min 1.55 kWh/lap = little regeneration to
  save energy with; FCY lap = 3.38 km at 50 km/h (ASSUMPTION)'
laps: 30
battery_kwh: 52.0
battery_temp_max_c: 58.0
temp_rise_c_per_lap: 0.8
thermal_base: 0.95
be_lap_kwh_range: [1.55, 2.2]
thermal_mode_range: [0.0, 3.0]
attack_mode: {soc_mult: 1.079, temp_mult: 1.023, time_mult: 0.983, max_activations: 2, max_laps: 2, min_laps: 1,
  first_lap: 3}
safety_car: {lap_time_s: 130.0, cooling_c_per_lap: 0.9, drive_energy_kwh_per_lap: 0.35, deduction_kwh_per_min: 1.0,
  weight_before: 1.0}
lap_time_table:
  be_lap_kwh: [1.5, 1.55, 1.6, 1.65, 1.7, 1.75, 1.8, 1.85, 1.9, 1.95, 2.0, 2.05, 2.1, 2.15, 2.2]
  thermal_mode: [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
  lap_time_s:
  - [97.5, 97.53, 97.56, 97.59, 97.62, 97.65, 97.68]
  - [97.1774, 97.2074, 97.2374, 97.2674, 97.2974, 97.3274, 97.3574]
  - [96.875, 96.905, 96.935, 96.965, 96.995, 97.025, 97.055]
  - [96.5909, 96.6209, 96.6509, 96.6809, 96.7109, 96.7409, 96.7709]
  - [96.3235, 96.3535, 96.3835, 96.4135, 96.4435, 96.4735, 96.5035]
  - [96.0714, 96.1014, 96.1314, 96.1614, 96.1914, 96.2214, 96.2514]
  - [95.8333, 95.8633, 95.8933, 95.9233, 95.9533, 95.9833, 96.0133]
  - [95.6081, 95.6381, 95.6681, 95.6981, 95.7281, 95.7581, 95.7881]
  - [95.3947, 95.4247, 95.4547, 95.4847, 95.5147, 95.5447, 95.5747]
  - [95.1923, 95.2223, 95.2523, 95.2823, 95.3123, 95.3423, 95.3723]
  - [95.0, 95.03, 95.06, 95.09, 95.12, 95.15, 95.18]
  - [94.8171, 94.8471, 94.8771, 94.9071, 94.9371, 94.9671, 94.9971]
  - [94.6429, 94.6729, 94.7029, 94.7329, 94.7629, 94.7929, 94.8229]
  - [94.4767, 94.5067, 94.5367, 94.5667, 94.5967, 94.6267, 94.6567]
  - [94.3182, 94.3482, 94.3782, 94.4082, 94.4382, 94.4682, 94.4982]
regulations: {preset: s6, fcy_lap_time_s: 243.4}
