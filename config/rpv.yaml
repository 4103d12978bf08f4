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
