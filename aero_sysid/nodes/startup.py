"""The Jazzy ``main()`` form shared by every node executable.

A refused parameter or model (an AeroSysidError) at construction is logged as one FATAL line and
exits 1; Ctrl-C during start-up (rclpy raises KeyboardInterrupt from its signal handler) exits 0
quietly; once spinning, Ctrl-C or an external shutdown ends the node cleanly with exit 0.

A node on the latency path (the estimator) spins with ``low_latency``: rclpy's EventsExecutor,
which dispatches each callback from C++ as its event arrives instead of rebuilding a wait set of
every entity in Python for each message, and a garbage collector that no longer scans the
start-up heap (torch and the model: a full collection over it stalls the node for tens of ms).
"""

import gc
from typing import Callable, Optional

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from aero_sysid.errors import AeroSysidError

# EventsExecutor.spin() and spin_once() without a timeout never dispatch in rclpy 7.1.6 (they
# spin a core instead); spin_once with a timeout does, and returns at once on shutdown.
SPIN_TIMEOUT_S = 0.1


def startup_failed(logger_name: str, exc: BaseException) -> int:
    """Log ``exc`` if it is a refusal, shut rclpy down, and return the exit status."""
    refused = isinstance(exc, AeroSysidError)
    if refused:
        rclpy.logging.get_logger(logger_name).fatal(str(exc))
    rclpy.try_shutdown()
    return 1 if refused else 0


def spin_low_latency(node: Node) -> None:
    """Spin ``node`` on an EventsExecutor until its context shuts down."""
    gc.collect()
    gc.freeze()        # what exists now is never collected: collections scan only new objects
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while node.context.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
    finally:
        executor.remove_node(node)
        executor.shutdown()


def run_node(make_node: Callable[[], Node], logger_name: str,
             args: Optional[list[str]] = None, *, low_latency: bool = False) -> int:
    """Init rclpy, build the node, spin it until shutdown; the process exit status.

    ``low_latency`` spins with :func:`spin_low_latency`, otherwise with ``rclpy.spin``.
    """
    rclpy.init(args=args)
    try:
        node = make_node()
    except (AeroSysidError, KeyboardInterrupt) as exc:
        return startup_failed(logger_name, exc)
    try:
        if low_latency:
            spin_low_latency(node)
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
