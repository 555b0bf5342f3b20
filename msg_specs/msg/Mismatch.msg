# A live mismatch between the force node's prediction and the measured wrench (the watcher,
# docs/force_node.md "Mismatch watch"): a region whose residual r = F_measured - F_model stayed
# significant against the noise for watch.hold_time. SI units (REP 103).

# Regions (the model's phases: free = FREE, EXITED; deformation = DEFORMATION, PUNCTURING;
# rupture = the window around FRACTURE or PUNCTURE; cutting = CUTTING, BEHIND_FRONT).
uint8 FREE=0
uint8 DEFORMATION=1
uint8 RUPTURE=2
uint8 CUTTING=3
# Levels (as diagnostic_msgs/DiagnosticStatus).
uint8 OK=0
uint8 WARN=1    # explained by the specimen terms, with a scale beyond watch.specimen_tolerance
uint8 ERROR=2   # beyond the noise after the specimen terms (out of contact: beyond the noise)

std_msgs/Header header         # stamp: the sample that completed the test; frame_id: pose frame

uint8 region                   # one of the region constants
string region_name             # 'free', 'deformation', 'rupture' or 'cutting'
uint8 level                    # WARN or ERROR
string level_name
builtin_interfaces/Time time_from   # the region's first sample of this insertion (free: visit)
builtin_interfaces/Time time_to     # its last sample tested
float64 depth_from             # m, shallowest depth of those samples
float64 depth_to               # m, deepest depth
uint32 n_samples               # measured samples tested
float64 noise_n                # N, noise standard deviation the test used
float64 size                   # RMS of the residual beyond the noise, noise units
float64 z                      # test statistic (excess variance over its standard error)
float64 bias_n                 # N, mean residual
float64 bias_noise             # mean residual, noise units
float64 slope_n_per_m          # N/m, least-squares slope of the residual over depth
float64 corr_speed             # correlation of the residual with the speed, -1..1
float64 corr_accel             # correlation with the acceleration, -1..1
float64 period_s               # s, dominant period in time; 0: none
float64 period_depth_m         # m, dominant period in depth; 0: none
float64 specimen_scale         # fitted scale of the model force (1: none)
float64 specimen_offset_n      # N, fitted offset while the model force is positive
string[] shape                 # e.g. 'bias', 'slope over depth', 'follows speed', 'periodic'
string[] effects               # library effects whose sensitivity matches best, best first
float64[] effect_scores        # fraction of the residual each explains, 0..1 (same order)
string detail                  # one sentence
