# force_node settings (ROS 2 parameter file; SI units). Reference: docs/force_node.md.
#
#   ros2 run tissue_force_ros force_node --ros-args \
#     --params-file $(ros2 pkg prefix tissue_force_ros)/share/tissue_force_ros/config/force_node.yaml \
#     --params-file PARAMS.yaml          # e.g. the file `tissue-force identify` writes
#
# A later --params-file overrides an earlier one key by key, so this file holds the node's own
# settings and no model namespace: without one (here or in a later file) the `preset` applies.
# Keyed `/**` (every node that loads it, in any namespace: -r __ns:=/psm1, launch/*.launch.py).
/**:
  ros__parameters:
    preset: sheep_cof_2019          # used when no three_phase:/layered: namespace is given
    # model: three_phase            # default: the namespace given, else the preset's model
    rate_hz: 1000.0                 # Hz, timer rate (read-only): one model step per tick
    entry_point: [0.0, 0.0, 0.0]    # m, in the pose frame
    axis: [0.0, 0.0, 1.0]           # insertion axis (normalised), depth x = (p - e) . u
    entry_from_first_contact: false # true: the entry point is the first accepted pose (touch-off)
    frame_id: tissue                # expected header.frame_id ('' = lock onto the first pose's)
    velocity_source: auto           # auto | twist | pose
    velocity_cutoff_hz: 20.0        # Hz, low-pass of the pose-derived speed (lag 1/(2 pi f_c))
    max_extrapolation: 0.002        # s, first-order hold of the newest pose (0 = zero-order)
    stale_timeout: 0.02             # s, input older than this is stale
    stale_ramp_time: 0.05           # s, linear ramp of a stale output to zero
    max_force_n: 1000.0             # N, clamp of the published |F|
    max_speed: 1.0                  # m/s, faster pose jumps and twists are rejected
    model_speed_max_mps: 0.0        # m/s, fastest insertion the set holds for (0: 500 mm/min)
    workspace_radius: 2.0           # m, farther tip positions are rejected
    future_tolerance: 0.02          # s, largest accepted lead of an input stamp (clock skew)
    apply_sensor_effects: false     # include sensor_bias_drift / sensor_delay / tool_inertia
    phase_hysteresis: 2.0e-5        # m, retreat behind the front before BEHIND_FRONT is reported
    diagnostics_period: 1.0         # s (read-only)
    wrench_deadline_periods: 5.0    # QoS deadline of the wrench = this / rate_hz s (read-only; 0 = none)
    # Effects: any parameter given enables the effect (or set effects.<name>.enabled), e.g.
    # effects:
    #   shaft_friction: {c_f: 2000.0, b_f: 0.0, v_s: 5.0e-4}
