# A policy certified by the safety gate (topic certified_policy). The fields up to
# model_id are the signed payload; mac is HMAC-SHA256 over their canonical form with
# the key shared by the gate and the flipper controller, which activates only
# certificates whose MAC verifies, that have not expired and whose nonce is new.

string FORMAT = "creps_ros.certificate"

string format
uint32 version
float64[6] omega
# the gate's verdict, "safe"
string verdict
string candidate_id
# gate clock [s]
float64 issued_at
float64 expires_at
string nonce
# the cautious simulator's model the policy was judged in
string model_id
# 64 lowercase hex digits
string mac
