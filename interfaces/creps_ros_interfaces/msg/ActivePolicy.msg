# The policy the flipper controller runs (topic flipper_controller/active_policy,
# transient local).

string candidate_id
float64[6] omega
string model_id
# the controller's clock when it activated the policy
builtin_interfaces/Time activated_at
