# One parameter file for the vehicle and every aero_sysid node (ROS 2 YAML parameter form).
# The same file is read by `aero-sysid` (--vehicle) and passed to nodes with --params-file.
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

# Node sections (names = node names). Omitted parameters keep their defaults; see
# `aero_sysid/nodes/parameters.py` and each node module for the full list with descriptions.
sampler:
  ros__parameters:
    sampler:
      inputs: [alpha, q_hat, airspeed, elevator, throttle]
      coefficients: [CL, CD, Cm]
      differentiator: centred   # training data: delay does not matter, accuracy does
      window: 9
      order: 2
      min_airspeed: 5.0         # m/s
      max_alpha: 0.785          # rad (45 deg)
      max_beta: 0.524           # rad (30 deg)

trainer:
  ros__parameters:
    sampler:                    # the names the samples must carry
      inputs: [alpha, q_hat, airspeed, elevator, throttle]
      coefficients: [CL, CD, Cm]
    buffer_size: 20000          # samples
    update_period: 1.0          # s between training updates
    time_budget: 0.5            # s of optimisation per update
    min_samples: 500            # before the first model
    checkpoint: ''              # file for each new model; '' = none
    resume: false               # start from the checkpoint when it exists
    training:
      hidden: [32, 32]
      ensemble: 3
      learning_rate: 0.003

estimator:
  ros__parameters:
    # `model` (checkpoint file) is deliberately not set here: a value in this file would take
    # precedence over `-p model:=FILE` on the command line. Without it the estimator waits for
    # the trainer's latched `model` topic.
    sampler:
      inputs: [alpha, q_hat, airspeed, elevator, throttle]
      coefficients: [CL, CD, Cm]
      differentiator: causal    # live: no delay
