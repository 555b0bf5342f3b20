# A change of the insertion phase, published when the force model enters a new phase.
# depth, velocity and force are the values at the change. SI units (REP 103).

# Phase constants (three_phase model: FREE..EXITED; layered model adds PUNCTURING).
uint8 FREE=0          # tip out of contact (x <= 0), site intact
uint8 DEFORMATION=1   # in contact, no fracture yet
uint8 CUTTING=2       # after fracture, tip at the crack front (x >= x_c)
uint8 BEHIND_FRONT=3  # after fracture, tip behind the crack front (x < x_c), elastic unloading
uint8 EXITED=4        # tip withdrawn (x <= 0) after fracture; site stays fractured until reset
uint8 PUNCTURING=5    # layered model: tip loading a fascia interface
uint8 STALE=6         # input stale, output ramping to zero

std_msgs/Header header  # stamp: sample time of the change; frame_id: frame of the tool pose

uint8 phase           # one of the constants above
string phase_name     # constant name, e.g. 'CUTTING'
string model          # 'three_phase' or 'layered'
int32 layer           # layered model: index of the layer the tip is in (0-based); -1 if none
float64 depth         # m, depth x along the insertion axis at the change
float64 velocity      # m/s, v = dx/dt at the change, positive while inserting
float64 force         # N, axial force at the change, positive when the tissue resists insertion
