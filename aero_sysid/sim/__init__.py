"""Nonlinear 6-DOF flight simulator of a small fixed-wing RPV whose aerodynamics are known exactly.

One module per idea: :mod:`~aero_sysid.sim.aerodynamics` (coefficients and their exact Jacobian),
:mod:`~aero_sysid.sim.propulsion`, :mod:`~aero_sysid.sim.actuators`,
:mod:`~aero_sysid.sim.rigid_body` (6-DOF equations, RK4), :mod:`~aero_sysid.sim.aircraft` (the
assembled equations of motion), :mod:`~aero_sysid.sim.trim` (trim and linearisation),
:mod:`~aero_sysid.sim.excitation`, :mod:`~aero_sysid.sim.turbulence` (Dryden),
:mod:`~aero_sysid.sim.sensors`, :mod:`~aero_sysid.sim.flight` (``simulate``),
:mod:`~aero_sysid.sim.bag_export` (rosbag2 writer) and :mod:`~aero_sysid.sim.scenarios` (the
shipped flights). Pure Python + numpy; nothing here imports rclpy.

Inside, the simulator uses aerospace axes (body FRD, world NED); the bag writer converts to the
REP-103 frames (base_link FLU, world ENU) of the interface.
"""
