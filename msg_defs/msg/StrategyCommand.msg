# Strategy decision for one lap, published by a strategist after it receives a CarState.

uint8 AM_NORMAL=0             # no attack-mode action
uint8 AM_ACTIVATE=1           # drive through the activation zone this lap (costs time)
uint8 AM_ATTACK=2             # run this lap in attack mode (extra power)

std_msgs/Header header        # stamp = time the command was produced
uint16 lap                    # the lap this command is for, 1-based
float64 be_lap_kwh            # battery energy budget for the lap, kWh
float64 thermal_mode          # cooling/thermal mode, 0..3 (dimensionless, continuous)
uint8 attack_mode             # one of the AM_ constants
string strategist             # name of the strategist that produced the command
float64 decision_time_s       # wall time the strategist took to decide, s
StrategyReason reason         # what the strategist was trading (margins, equivalence factors or cost-to-go, runner-up)
