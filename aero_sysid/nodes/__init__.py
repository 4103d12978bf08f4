"""The ROS 2 nodes: thin wrappers (parameters, QoS, subscriptions, timers) over the core.

``sampler`` turns vehicle state into coefficient samples, ``trainer`` fits the network on them
incrementally, ``estimator`` publishes coefficients and derivatives for every state sample.
"""

from aero_sysid.nodes.interrupt import quiet_keyboard_interrupt

# Runs before a node executable imports rclpy and torch (seconds): Ctrl-C meanwhile is quiet.
quiet_keyboard_interrupt()
