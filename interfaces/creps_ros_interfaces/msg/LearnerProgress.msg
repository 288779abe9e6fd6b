# What the learner is doing (topic learner/progress): one message per attempt of a
# request_policy call, per step of a simulation phase and per real update.

string PHASE_REQUEST_POLICY = "request_policy"
string PHASE_SIM = "sim"
string PHASE_UPDATE = "update"

builtin_interfaces/Time stamp
string phase
# the learner's iteration
uint32 iteration
# PHASE_REQUEST_POLICY: the attempt and the candidate sent on it
uint32 attempt
string candidate_id
# PHASE_SIM: variant rollouts done of total in the iteration under way
uint32 done
uint32 total
# PHASE_SIM: an iteration finished; PHASE_UPDATE: a real update finished. The batch
# figures and the solver's status follow ("noise_floor": the step was cut)
bool finished_iteration
float64 mean_reward
ConstraintValue[] mean_constraints
string status
# PHASE_SIM: the phase ended (finished, cancelled or failed); failed holds the error
bool finished
string failed
# PHASE_UPDATE: the update's record (docs/method.md, "Small noisy batches"): eta, the KL
# of the weights and of the refitted policy, how far the mean moved in old-policy
# standard deviations, the episode-reward noise used and eta's floor from it, whether
# the step was cut to that floor, and a line saying why
float64 eta
float64 weight_kl
float64 policy_kl
float64 mean_shift
float64 reward_noise
float64 eta_floor
bool step_cut
string why
