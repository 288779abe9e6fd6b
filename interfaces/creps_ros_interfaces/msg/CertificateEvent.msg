# The flipper controller accepted or rejected a certificate
# (topic flipper_controller/certificate_events).

# stamp: the controller's clock when it judged the certificate; frame_id empty
std_msgs/Header header
bool accepted
string reason
# set when accepted
string candidate_id
float64[] omega
