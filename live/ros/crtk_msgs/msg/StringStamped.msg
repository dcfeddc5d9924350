# A stamped string (crtk_msgs/StringStamped), written from the CRTK specification: the
# state_command topic carries enable, disable, pause, resume, home, unhome.
Header header
string string
