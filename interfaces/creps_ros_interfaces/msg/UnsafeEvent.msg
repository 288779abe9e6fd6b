# The rover became unsafe (topic unsafe_events).

# stamp: the robot's clock when the event was published; frame_id: the robot's body frame
std_msgs/Header header
# when the event happened, since the episode's start
builtin_interfaces/Duration episode_time
# what fired: CAUSE_TIP_OVER, CAUSE_HARD_HIT, CAUSE_SELF_COLLISION, CAUSE_SCANNER_CONTACT
string CAUSE_TIP_OVER = "tip_over"
string CAUSE_HARD_HIT = "hard_hit"
string CAUSE_SELF_COLLISION = "self_collision"
string CAUSE_SCANNER_CONTACT = "scanner_contact"
string cause
# the signal value that fired, in SI units: tip_over the body tilt [rad]; hard_hit the
# windowed acceleration [m/s^2]; self_collision and scanner_contact the contact count
float64 value
