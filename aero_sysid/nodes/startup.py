"""What a node's ``main`` does when the node cannot be constructed.

A refused parameter or model (an AeroSysidError) is logged as one FATAL line and exits 1; Ctrl-C
during start-up (rclpy raises KeyboardInterrupt from its signal handler) exits 0 quietly.
"""

import rclpy

from aero_sysid.errors import AeroSysidError


def startup_failed(logger_name: str, exc: BaseException) -> int:
    """Log ``exc`` if it is a refusal, shut rclpy down, and return the exit status."""
    refused = isinstance(exc, AeroSysidError)
    if refused:
        rclpy.logging.get_logger(logger_name).fatal(str(exc))
    rclpy.try_shutdown()
    return 1 if refused else 0
