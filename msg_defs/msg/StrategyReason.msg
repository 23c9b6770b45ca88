# Why a strategist chose its command: what it was trading on this lap (carried by
# StrategyCommand.reason). A field that does not apply to a strategist is NaN (equivalence
# factors for the DP policies, cost-to-go for A-ECMS, costs for the baseline heuristic).

uint8 NO_RUNNER_UP=255        # runner_up_attack_mode when no alternative was scored

float64 energy_margin_kwh     # energy left after this lap above the least the remaining laps need (BE_min each, compulsory attack laps included), kWh
float64 thermal_margin_c      # T_max minus the battery temperature after this lap minus the least heating of the remaining laps (TM max each), degC
float64 sc_reserve_kwh        # part of energy_margin_kwh the strategist holds back for safety-car laps to come, kWh
float64 s_soc                 # A-ECMS SOC equivalence factor at this state and lap (eq. 6), dimensionless
float64 s_t                   # A-ECMS temperature equivalence factor (eq. 6), dimensionless
float64 cost_to_go_s          # DP policy / SDP: (expected) weighted race time from this lap to the flag, s
string cost_unit              # unit of cost and runner_up_cost: "s" (DP: weighted s to the flag) or "s_eq" (A-ECMS: eq. 6 / ((1-s_SOC)(1-s_T)), lap time with energy and heat priced in s)
float64 cost                  # cost of the chosen command
float64 runner_up_be_lap_kwh  # the best command not chosen: another attack-mode choice if the rules allow one, else another BE_lap, kWh
float64 runner_up_thermal_mode  # its thermal mode, 0..3 (dimensionless)
uint8 runner_up_attack_mode   # its attack mode (AM_ constants of StrategyCommand), NO_RUNNER_UP if none
float64 runner_up_cost        # its cost; runner_up_cost - cost = what the choice gained
float64 energy_bias_est       # learnt energy bias m of the real car: it draws (1 + m) x the model's energy (0 = the model), dimensionless
float64 energy_bias_sd        # standard deviation of energy_bias_est, dimensionless
float64 heat_bias_est         # learnt heating bias h: the battery heats (1 + h) x eq. 2's rise, dimensionless
float64 heat_bias_sd          # standard deviation of heat_bias_est, dimensionless
float64 car_energy_margin_kwh # energy kept to the flag for what is still unknown of the car (a chance constraint on finishing), kWh
float64 car_thermal_margin_c  # temperature kept below T_max for what is still unknown of the car, degC
string note                   # the trade in one line, for people
