# One recorded episode of the learner's dataset (topic learner/episodes).

string SOURCE_REAL = "real"
string SOURCE_SIM = "sim"

uint64 episode_id
string candidate_id
float64[6] omega
# distance along the start heading / (speed x duration)
float64 reward
# [safety, within joint limits], each 0..1
float64[] constraints
string source
uint32 iteration
# seconds since the Unix epoch
float64 wall_time
# an aborted episode uses up its candidate and never enters an update
bool aborted
string abort_reason
# [m]
float64 distance
uint32 n_events
# the first unsafe events, as received
UnsafeEvent[] events
# fraction of the episode the controller held its safe pose
float64 safe_pose_fraction

================================================================================
MSG: creps_ros_interfaces/UnsafeEvent
# The rover became unsafe (topic unsafe_events).

# simulation clock [s]
float64 time
# time since the episode's start [s]
float64 episode_time
# what fired, e.g. "tip_over", "hard_hit", "self_collision", "scanner_contact"
string cause
# the signal value that fired (tilt [deg], impact, contact count)
float64 value
