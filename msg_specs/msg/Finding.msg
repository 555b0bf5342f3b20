# One effect a diagnosis names: a `findings` entry of the diagnosis document (SPEC section 6,
# schema tissue_force.diagnosis/1). SI units (REP 103).

string effect                  # canonical effect name, e.g. 'shaft_friction'
float64 confidence             # calibrated confidence, 0..1
string[] phases                # phases where it acts, e.g. ['cutting']
float64[] depth_m              # m, [from, to] depth range where it acts; empty if none
string[] parameter_names       # the effect's parameters (docs/diagnose.md), same order as values
float64[] parameter_values     # SI values of parameter_names (N/m, s, m, ...)
float64 heldout_nrmsd_before   # NRMSD over its region without it (fraction; in-sample if no_heldout)
float64 heldout_nrmsd_after    # NRMSD over its region with it (fraction)
float64 delta_bic              # BIC change when it is added (negative: better)
string explanation             # one plain sentence
