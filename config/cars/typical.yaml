# What a team should expect of a real car against its per-lap model (fe_strategy_ros.core.car).
# Per race (unknown to the strategist): energy bias m, heating bias h, lap-time offset, sensor
# biases, each uniform in its range. Per lap: the spreads. ASSUMED values (no team publishes
# them): a driver hits an energy target to within about 1 %, consumption differs from the model by
# a few percent (ambient, tyres, traffic, drafting), a hot day heats the battery up to 10 % more,
# a BMS SOC estimate is good to about 0.3 % (here a per-race bias of up to 0.2 % plus 0.2 % noise
# per reading).
name: typical
description: per-race biases m +-3 %, h +-10 %; per lap sigma_e 1 %, sigma_h 5 %, 0.3 s; SOC sensor bias +-0.2 % + noise 0.2 %, temperature sensor +-0.3 C + 0.1 C
sigma_e: 0.01
energy_bias: [-0.03, 0.03]
sigma_h: 0.05
heat_bias: [-0.10, 0.10]
sigma_t_s: 0.3
lap_time_offset_s: [-0.5, 0.5]
sc_sigma_e: 0.003
sc_sigma_h: 0.02
soc_sensor_bias: [-0.002, 0.002]
soc_sensor_sigma: 0.002
temp_sensor_bias_c: [-0.3, 0.3]
temp_sensor_sigma_c: 0.1
