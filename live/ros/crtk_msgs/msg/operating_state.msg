# CRTK operating state (crtk_msgs/operating_state), written from the CRTK specification
# (collaborative-robotics "Robot API status"): state is one of DISABLED, ENABLED, PAUSED, FAULT;
# is_homed is true once the arm has been homed; is_busy while a move (trajectory, homing) runs.
Header header
string state
bool is_homed
bool is_busy
