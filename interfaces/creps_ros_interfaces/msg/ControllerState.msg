# What the flipper controller decided on one command (topic flipper_controller/state).

uint8 MODE_SAFE = 0
uint8 MODE_POLICY = 1
uint8 MODE_SHIELD = 2

std_msgs/Header header
# body pitch per REP-103, positive = nose down [rad]
float64 pitch
# terrain height 0.20 m ahead of the body relative to the ground under it [m]
float64 height_ahead
# commanded flipper angles [rad]; 0 = in the track plane, positive raises the tip
float64 front
float64 rear
# MODE_POLICY: the certified policy ran; MODE_SAFE: the safe pose (watchdog, no
# policy, stale input, or the controller disabled); MODE_SHIELD: the tilt shield
# latched (body tilt above its latch threshold, or not measurable): the recovery
# pose, held until the tilt is below the release threshold
uint8 mode
# a commanded angle was clipped to the joint limits
bool saturated
