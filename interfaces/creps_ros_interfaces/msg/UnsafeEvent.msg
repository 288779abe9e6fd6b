# The rover became unsafe (topic unsafe_events).

# simulation clock [s]
float64 time
# time since the episode's start [s]
float64 episode_time
# what fired, e.g. "tip_over", "hard_hit", "self_collision", "scanner_contact"
string cause
# the signal value that fired (tilt [deg], impact, contact count)
float64 value
