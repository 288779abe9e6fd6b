# What the learner is doing (topic learner/progress): one message per attempt of a
# request_policy call and per step of a simulation phase.

string PHASE_REQUEST_POLICY = "request_policy"
string PHASE_SIM = "sim"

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
# PHASE_SIM: an iteration finished; its batch figures and the solver's status follow
bool finished_iteration
float64 mean_reward
float64[] mean_constraints
string status
# PHASE_SIM: the phase ended (finished, cancelled or failed); failed holds the error
bool finished
string failed
