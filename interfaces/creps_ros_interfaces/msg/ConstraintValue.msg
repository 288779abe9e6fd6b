# One named constraint value of an episode or a batch (creps_ros.core.task.CONSTRAINT_NAMES).
# An episode: "safety" is 1 if it was safe, else 0; "within_limits" the fraction of its
# control steps inside the flipper joint limits. A batch: their means. Each 0..1; CREPS
# keeps the mean of each above its bound.

string SAFETY = "safety"
string WITHIN_LIMITS = "within_limits"

string name
float64 value
