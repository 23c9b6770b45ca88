# State of the car published by the plant after each completed lap (and once before the start).

# Bits of command_flags: what was done to the command of the lap just completed.
uint32 FLAG_BE_CLAMPED=1      # energy budget be_lap_kwh clamped to its feasible range
uint32 FLAG_TM_CLAMPED=2      # thermal_mode clamped to 0..3
uint32 FLAG_AM_CORRECTED=4    # attack_mode request not allowed by the rules, corrected
uint32 FLAG_NAN_REPLACED=8    # a NaN/inf field of the command replaced by a default
uint32 FLAG_WRONG_LAP=16      # command was for another lap than the one driven
uint32 FLAG_FALLBACK=32       # no valid command in time: fallback policy used
uint32 FLAG_SAFETY_CAR=64     # command ignored because the lap ran under safety car

std_msgs/Header header        # stamp = time the state was produced (sim or wall clock)
uint16 lap_completed          # laps completed, 0 = before the start
uint16 total_laps             # laps in the race (as known so far: timed/extended races can change it)
uint16 laps_remaining         # laps still to run as known so far (total_laps - lap_completed)
float64 energy_deducted_kwh   # energy the regulations have taken so far (SC/FCY energy rule), kWh
string regulations            # race format preset: paper, s6, s7, s8, gen3 (docs/regulations.md)
float64 soc                   # battery state of charge, 0..1 (fraction, 1 = full)
float64 battery_temp_c        # battery temperature, degC
float64 battery_temp_start_c  # battery temperature at the start of the race [C]
bool safety_car_next_lap      # safety car on track for the coming lap
bool safety_car_last_lap      # safety car was on track during the lap just completed
uint8 am_state                # attack-mode state of the lap just completed: 0 normal, 1 activate, 2 attack
uint8 am_attack_laps_left     # attack laps still available in the current activation
uint8 am_activations_used     # attack-mode activations used so far
float64 last_lap_time_s       # time of the lap just completed, s
float64 race_time_s           # race time elapsed since the start, s
float64 energy_used_kwh       # battery energy used since the start, kWh
float64 last_be_lap_kwh       # energy budget applied on the lap just completed, kWh
float64 last_thermal_mode     # thermal mode applied on the lap just completed, 0..3 (dimensionless)
uint32 command_flags          # bitmask of the FLAG_ values applied to the command of the lap just completed
string command_note           # human-readable reason for the flags (empty if none)
bool race_finished            # true once the last lap is completed
