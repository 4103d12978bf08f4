# One parameter file for the vehicle and every aero_sysid node (ROS 2 YAML parameter form).
# The same file is read by `aero-sysid` (--vehicle) and passed to nodes with --params-file.
#
# Everything sits under `/**` on purpose: rclpy applies a file's `/**` section, then the node's
# own section, and a `-p name:=value` on the command line ranks with `/**`, so a value in a node
# section would silently beat `-p`. Per-node defaults (the sampler node's centred
# differentiator, the estimator's causal one) live in the code instead; docs/parameters.md lists
# every parameter and the precedence for each node.
/**:
  ros__parameters:
    vehicle:
      mass: 28.0          # kg
      ixx: 2.6            # kg·m², aerospace body axes (x fwd, y right, z down)
      iyy: 4.1
      izz: 6.3
      ixz: 0.15
      wing_area: 1.8      # S, m²
      chord: 0.48         # mean aerodynamic chord c̄, m
      span: 3.8           # b, m
      air_density: 0.0    # kg/m³; 0.0: ISA density at the odometry altitude
    sampler:              # the model's names (every node that samples or estimates)
      inputs: [alpha, q_hat, airspeed, elevator, throttle]
      coefficients: [CL, CD, Cm]
      roll_gust: false    # the package's simulator flies no rotational gusts (real air does)
    training:             # trainer node and `aero-sysid fit`
      hidden: [32, 32]
      ensemble: 3
      learning_rate: 0.003
    # Not set here, so `-p` always works: the estimator's `model` (without it the estimator
    # waits for the trainer's latched `model` topic) and the trainer's `checkpoint`/`resume`.
