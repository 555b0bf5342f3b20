# Every topic and service the tissue_force_ros nodes use: the single source of names, types and QoS.
# Nodes read it through tissue_force_ros.interfaces (topic(), qos_profile(), msg_type()); no node keeps
# a second copy of a name or a QoS setting. A test checks the live graph against this file.
#
# Schema (tissue_force.interfaces/1):
#   qos_profiles: NAME -> {reliability: reliable|best_effort, durability: volatile|transient_local,
#                          history: keep_last|keep_all, depth: int >= 1 (keep_last), description}
#   nodes: NODE -> {description, topics: KEY -> ENTRY, services: KEY -> ENTRY,
#                   actions: KEY -> ENTRY}
#   ENTRY: name      ROS name. Relative ('tool/pose') resolves in the node's namespace, so that
#                    `--ros-args -r __ns:=/psm1` moves it (/psm1/tool/pose); '~/x' is private
#                    to the node (/<ns>/<node>/x); absolute ('/x') only for the graph-wide
#                    /diagnostics and /clock, which stay where they are in any namespace
#          type      'pkg/msg/Type', 'pkg/srv/Type' or 'pkg/action/Type'
#          direction topics: 'in' = the node subscribes, 'out' = the node publishes;
#                    services and actions: 'in' = the node serves it, 'out' = the node calls it
#          (an action's qos names its goal/result/cancel services' profile; its feedback and
#          status topics keep rclpy's ActionServer defaults)
#          qos       a key of qos_profiles
#          units     field path -> unit (SI, REP 103); {} when the type carries no quantities
#          optional  true when the node runs without it (default false)
#          description
# Axial force F is positive when the tissue resists insertion; a WrenchStamped carries the force the
# tissue exerts on the tool, -F*u (SPEC.md section 1).
schema: tissue_force.interfaces/1

qos_profiles:
  sensor_data:
    description: >-
      High-rate measurements: best effort, newest samples win. Depth 10, unlike rclpy's
      qos_profile_sensor_data (depth 5).
    reliability: best_effort
    durability: volatile
    history: keep_last
    depth: 10
  reliable:
    description: Default for streams that must not drop (the ROS 2 default profile).
    reliability: reliable
    durability: volatile
    history: keep_last
    depth: 10
  latched:
    description: Last value held for late subscribers (subscribe with the same profile).
    reliability: reliable
    durability: transient_local
    history: keep_last
    depth: 1
  events:
    description: Discrete events; a deep queue so that a burst (puncture after puncture) is kept.
    reliability: reliable
    durability: volatile
    history: keep_last
    depth: 100
  services:
    description: rclpy's qos_profile_services_default.
    reliability: reliable
    durability: volatile
    history: keep_last
    depth: 10

nodes:
  force_node:
    description: Real-time force model; tool pose (and twist) in, predicted wrench, phase and events out.
    topics:
      pose:
        name: tool/pose
        type: geometry_msgs/msg/PoseStamped
        direction: in
        qos: sensor_data
        units: {pose.position: m, pose.orientation: unit quaternion}
        description: Tool tip pose in the tissue frame; header.stamp is the sample time.
      twist:
        name: tool/twist
        type: geometry_msgs/msg/TwistStamped
        direction: in
        qos: sensor_data
        optional: true
        units: {twist.linear: m/s, twist.angular: rad/s}
        description: Tool tip velocity; derived from the pose when absent.
      wrench:
        name: tissue_force/wrench
        type: geometry_msgs/msg/WrenchStamped
        direction: out
        qos: reliable
        units: {wrench.force: N, wrench.torque: N.m}
        description: Predicted force of the tissue on the tool (-F*u), in the pose frame.
      phase:
        name: tissue_force/phase
        type: tissue_force_msgs/msg/Phase
        direction: out
        qos: latched
        units: {depth: m, velocity: m/s, force: N}
        description: Phase changes with depth, velocity and axial force at the change (latched).
      events:
        name: tissue_force/events
        type: tissue_force_msgs/msg/Event
        direction: out
        qos: events
        units: {depth: m, velocity: m/s, force: N}
        description: Fracture, puncture of layer N, exit, reset, fault, stale, recovered, contact.
      diagnostics:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        direction: out
        qos: reliable
        units: {status.values: 'SI, unit named in each key'}
        description: Node health (input rate and age, phase, model, the mismatch watch).
      measured_wrench:
        name: tool/wrench
        type: geometry_msgs/msg/WrenchStamped
        direction: in
        qos: sensor_data
        optional: true
        units: {wrench.force: N, wrench.torque: N.m}
        description: >-
          Measured wrench of an F/T sensor (the force of the tissue on the tool; frame_id the
          pose frame or the tool frame, rotated by the pose orientation); when present the
          mismatch watch compares it with the prediction at its stamp.
      residual:
        name: tissue_force/residual
        type: geometry_msgs/msg/WrenchStamped
        direction: out
        qos: reliable
        units: {wrench.force: N, wrench.torque: N.m}
        description: >-
          Measured minus predicted wrench at each measured stamp, in the pose frame (axial
          residual r = F_measured - F_model along -u, the measured lateral force, the measured
          torque).
      mismatch:
        name: tissue_force/mismatch
        type: tissue_force_msgs/msg/Mismatch
        direction: out
        qos: events
        units: {depth_from: m, depth_to: m, noise_n: N, bias_n: N, slope_n_per_m: N/m,
                period_s: s, period_depth_m: m, specimen_offset_n: N}
        description: >-
          A region whose residual stayed significant against the noise: where, how large,
          its shape and the library effects that match it best.
    services:
      reset:
        name: ~/reset
        type: std_srvs/srv/Trigger
        direction: in
        qos: services
        units: {}
        description: Reset the model state of the insertion site (phase FREE, intact).
      set_preset:
        name: ~/set_preset
        type: tissue_force_msgs/srv/SetPreset
        direction: in
        qos: services
        units: {}
        description: Load a named parameter preset and reset.
    actions:
      diagnose_recent:
        name: ~/diagnose_recent
        type: tissue_force_msgs/action/Diagnose
        direction: in
        qos: services
        units: {result.baseline_nrmsd: fraction, result.baseline_heldout_nrmsd: fraction,
                result.findings.depth_m: m, result.noise_n: N, result.elapsed_s: s,
                feedback.elapsed_s: s}
        description: >-
          The offline diagnosis of the last watch.insertions insertions (poses and measured
          wrenches) with the node's own parameters as the given model, in a worker process;
          the goal's bags and model are not used.

  identify_node:
    description: Fits model parameters and diagnoses mismatch from bags, on request.
    topics:
      result:
        name: ~/result
        type: std_msgs/msg/String
        direction: out
        qos: latched
        units: {data: 'JSON document, SI units inside'}
        description: JSON result of the last fit or diagnosis (latched).
    services:
      fit:
        name: ~/fit
        type: std_srvs/srv/Trigger
        direction: in
        qos: services
        units: {}
        description: Run identification on the configured bags; result on ~/result.
      diagnose:
        name: ~/diagnose
        type: std_srvs/srv/Trigger
        direction: in
        qos: services
        units: {}
        description: Run the diagnosis on the configured bags; result on ~/result.
    actions:
      identify:
        name: ~/identify
        type: tissue_force_msgs/action/Identify
        direction: in
        qos: services
        units: {result.nrmsd: fraction, result.noise_n: N, result.trial_nrmsd: fraction,
                result.trial_speed: m/s, result.elapsed_s: s, feedback.elapsed_s: s}
        description: >-
          Identification of the goal's bags (or the node's) in a worker process: feedback with
          the stage and its count, cancel stops the worker, a typed result with the paths
          written; also on ~/result.
      diagnosis:
        name: ~/diagnosis
        type: tissue_force_msgs/action/Diagnose
        direction: in
        qos: services
        units: {result.baseline_nrmsd: fraction, result.baseline_heldout_nrmsd: fraction,
                result.findings.depth_m: m, result.findings.parameter_values: SI (docs/diagnose.md),
                result.noise_n: N, result.elapsed_s: s, feedback.elapsed_s: s}
        description: >-
          Diagnosis of the goal's bags (or the node's) in a worker process: feedback with the
          step and its count, cancel stops the worker, a typed result (verdict, findings) with
          the paths written; also on ~/result.

  replay:
    description: >-
      Publishes a bag's topics with /clock. Bag topics are published reliable (a reliable publisher
      matches both best-effort and reliable subscribers). It publishes each topic under the name
      recorded in the bag, absolute in the package's bags (/tool/pose): in a namespace, remap
      them onto the relative names below (-r /tool/pose:=tool/pose, as launch/offline.launch.py
      does).
    topics:
      clock:
        name: /clock
        type: rosgraph_msgs/msg/Clock
        direction: out
        qos: reliable
        units: {clock: 's + ns (builtin_interfaces/Time)'}
        description: Simulated time from the bag's header stamps.
      pose:
        name: tool/pose
        type: geometry_msgs/msg/PoseStamped
        direction: out
        qos: reliable
        units: {pose.position: m, pose.orientation: unit quaternion}
        description: Recorded tool tip pose.
      twist:
        name: tool/twist
        type: geometry_msgs/msg/TwistStamped
        direction: out
        qos: reliable
        optional: true
        units: {twist.linear: m/s, twist.angular: rad/s}
        description: Recorded tool velocity, when the bag has it.
      wrench:
        name: tool/wrench
        type: geometry_msgs/msg/WrenchStamped
        direction: out
        qos: reliable
        optional: true
        units: {wrench.force: N, wrench.torque: N.m}
        description: >-
          Recorded measured force of the tissue on the tool; frame_id is the pose frame or the tool
          frame.

  monitor:
    description: Live view of the force node outputs, beside the measured wrench when there is one.
    topics:
      wrench:
        name: tissue_force/wrench
        type: geometry_msgs/msg/WrenchStamped
        direction: in
        qos: reliable
        units: {wrench.force: N, wrench.torque: N.m}
        description: Predicted wrench.
      phase:
        name: tissue_force/phase
        type: tissue_force_msgs/msg/Phase
        direction: in
        qos: latched
        units: {depth: m, velocity: m/s, force: N}
        description: Phase changes (latched, so a late monitor sees the current phase).
      events:
        name: tissue_force/events
        type: tissue_force_msgs/msg/Event
        direction: in
        qos: events
        units: {depth: m, velocity: m/s, force: N}
        description: Events.
      diagnostics:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        direction: in
        qos: reliable
        optional: true
        units: {status.values: 'SI, unit named in each key'}
        description: Node health.
      measured_wrench:
        name: tool/wrench
        type: geometry_msgs/msg/WrenchStamped
        direction: in
        qos: sensor_data
        optional: true
        units: {wrench.force: N, wrench.torque: N.m}
        description: Measured wrench, for comparison, when a rig or a replay publishes it.
      residual:
        name: tissue_force/residual
        type: geometry_msgs/msg/WrenchStamped
        direction: in
        qos: reliable
        optional: true
        units: {wrench.force: N, wrench.torque: N.m}
        description: The force node's residual, measured minus model (its mismatch watch).
      mismatch:
        name: tissue_force/mismatch
        type: tissue_force_msgs/msg/Mismatch
        direction: in
        qos: events
        optional: true
        units: {depth_from: m, depth_to: m, noise_n: N, bias_n: N}
        description: Mismatch events of the force node's watch.
