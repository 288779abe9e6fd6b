# The learner's upper-level policy (topic learner/policy, transient local), published at
# start-up and after every update. mean and std summarise the distribution over omega
# (W1..W6); document is the whole policy in the package's policy file format (JSON,
# docs/method.md), the same text a policy file holds.

string KIND_LINEAR_GAUSSIAN = "linear_gaussian"
string KIND_IMPORTANCE_SAMPLING = "importance_sampling"

string kind
# the learner's iteration
uint32 iteration
float64[6] mean
# marginal standard deviations
float64[6] std
string document
