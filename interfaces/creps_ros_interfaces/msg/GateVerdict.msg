# The safety gate's answer for one candidate (topic safety_gate/verdicts).

string STATUS_SAFE = "safe"
string STATUS_UNSAFE = "unsafe"
string STATUS_REJECTED = "rejected"

string candidate_id
# STATUS_SAFE: safe in every model variant (a certificate follows);
# STATUS_UNSAFE: unsafe in at least one; STATUS_REJECTED: not evaluated (malformed,
# unauthenticated, replayed, queue full, evaluation failed), see reason
string status
# status == STATUS_SAFE
bool safe
string reason
# empty when the candidate could not be read
float64[] omega
# worst case over the variants; NaN and empty when not evaluated
float64 reward
ConstraintValue[] constraints
# the variant whose unsafe event came first; empty when safe or not evaluated
string failing_variant
string event
Margin[] margins
# wall time the evaluation took [s]
float64 seconds
# the gate's HMAC over (candidate_id, status), checked by the learner
string mac
