# Summary of a finished race, published once by the plant.

std_msgs/Header header        # stamp = time the result was produced
uint16 total_laps             # laps in the race
float64 race_time_s           # total race time, s
float64 weighted_cost_s       # objective: race time plus weighted penalties, s
bool feasible                 # true if every constraint (energy, temperature, rules) held
string infeasible_reason      # why the race was infeasible (empty if feasible)
float64 final_soc             # state of charge at the finish, 0..1 (fraction)
float64 final_battery_temp_c  # battery temperature at the finish, degC
uint16[] fallback_laps        # laps (1-based) driven on the fallback policy
float64[] lap_time_s          # time of each lap, s (index 0 = lap 1)
