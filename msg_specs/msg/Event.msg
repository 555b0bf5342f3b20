# A discrete insertion event. depth, velocity and force are the values at the event.
# SI units (REP 103).

# Event kinds.
uint8 FRACTURE=0   # three_phase model: first fracture (x >= X_f(v)); force = F_f*
uint8 PUNCTURE=1   # layered model: puncture of interface/layer `layer` (force drop)
uint8 EXIT=2       # tip left the tissue (x <= 0) after fracture
uint8 RESET=3      # model state reset (service ~/reset or preset change)
uint8 FAULT=4      # input or model fault; see detail
uint8 STALE=5      # input went stale; output ramps to zero
uint8 RECOVERED=6  # input fresh again after STALE or FAULT
uint8 CONTACT=7    # first contact of the tip with the surface (x crosses 0 inwards)

std_msgs/Header header  # stamp: sample time of the event; frame_id: frame of the tool pose

uint8 kind         # one of the constants above
string kind_name   # constant name, e.g. 'FRACTURE'
int32 layer        # layer (layered model) the event belongs to; -1 if n/a
float64 depth      # m, depth x along the insertion axis at the event
float64 velocity   # m/s, v = dx/dt at the event, positive while inserting
float64 force      # N, axial force at the event, positive when the tissue resists insertion
string detail      # human-readable detail (fault reason, preset name, ...); may be empty
