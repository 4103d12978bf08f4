"""The Jazzy ``main()`` form shared by every node executable.

A refused parameter or model (an AeroSysidError) at construction is logged as one FATAL line and
exits 1; Ctrl-C during start-up (rclpy raises KeyboardInterrupt from its signal handler) exits 0
quietly; once spinning, Ctrl-C or an external shutdown ends the node cleanly with exit 0.
"""

from typing import Callable, Optional

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from aero_sysid.errors import AeroSysidError


def startup_failed(logger_name: str, exc: BaseException) -> int:
    """Log ``exc`` if it is a refusal, shut rclpy down, and return the exit status."""
    refused = isinstance(exc, AeroSysidError)
    if refused:
        rclpy.logging.get_logger(logger_name).fatal(str(exc))
    rclpy.try_shutdown()
    return 1 if refused else 0


def run_node(make_node: Callable[[], Node], logger_name: str,
             args: Optional[list[str]] = None) -> int:
    """Init rclpy, build the node, spin it until shutdown; the process exit status."""
    rclpy.init(args=args)
    try:
        node = make_node()
    except (AeroSysidError, KeyboardInterrupt) as exc:
        return startup_failed(logger_name, exc)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
