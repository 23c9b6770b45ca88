# The strategist's model itself: every disturbance 0 (the paper's plant, eq. 1-2, bit for bit).
# The default car of every command; the paper replication (Table 3) runs on it.
name: exact
description: the strategist's model itself (no disturbance)
