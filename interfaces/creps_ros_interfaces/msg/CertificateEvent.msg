# The flipper controller accepted or rejected a certificate
# (topic flipper_controller/certificate_events).

# controller clock [s]
float64 time
bool accepted
string reason
# set when accepted
string candidate_id
float64[] omega
