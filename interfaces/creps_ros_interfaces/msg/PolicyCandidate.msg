# A policy the learner asks the safety gate to judge (topic safety_gate/candidates).
# omega: the linear flipper policy, W1..W6 (front pitch gain [rad/rad], front
# height-ahead gain [rad/m], front bias [rad], then the same for the rear pair).

# unique per request; carries a random suffix
string candidate_id
float64[6] omega
# the learner's CREPS iteration the candidate was sampled in
uint32 iteration
# HMAC-SHA256 (64 lowercase hex digits) with the key shared with the gate, over
# candidate_id and omega: the gate evaluates only signed candidates
string mac
