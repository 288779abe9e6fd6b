# The policy the flipper controller runs (topic flipper_controller/active_policy,
# transient local).

string candidate_id
float64[6] omega
string model_id
# controller clock [s]
float64 activated_at
