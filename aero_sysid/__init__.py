"""aero_sysid: neural-network identification of aircraft aerodynamics with live derivatives.

The core (kinematics, network, training, baselines, simulator) is plain Python and imports no
rclpy; the ROS 2 nodes in :mod:`aero_sysid.nodes` are thin wrappers over it.
"""

__version__ = '0.1.0'
