# One recorded episode of the learner's dataset (topic learner/episodes).

string SOURCE_REAL = "real"
string SOURCE_SIM = "sim"

uint64 episode_id
string candidate_id
float64[6] omega
# distance along the start heading / (speed x duration)
float64 reward
# safety and within_limits, each 0..1 (ConstraintValue)
ConstraintValue[] constraints
string source
uint32 iteration
# the learner's system clock (not sim time) when the episode was recorded
builtin_interfaces/Time wall_time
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
