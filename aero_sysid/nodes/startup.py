"""The Jazzy ``main()`` form shared by every node executable.

A refused parameter or model (an AeroSysidError) at construction is logged as one FATAL line and
exits 1. Ctrl-C and SIGTERM are a flag (:class:`~aero_sysid.nodes.interrupt.StopRequest`) from
before ``rclpy.init`` to the end, not rclpy's handler (which raises KeyboardInterrupt wherever the
node is: in a callback, the executor prints it as a FATAL traceback): at any point, during
start-up or spinning, the node stops quietly with exit 0, as on an external shutdown.

A node on the latency path (the estimator) spins with ``low_latency``: rclpy's EventsExecutor,
which dispatches each callback from C++ as its event arrives instead of rebuilding a wait set of
every entity in Python for each message, and a garbage collector that no longer scans the
start-up heap (torch and the model: a full collection over it stalls the node for tens of ms).
"""

import gc
from typing import Callable, Optional

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from aero_sysid.errors import AeroSysidError
from aero_sysid.nodes.interrupt import StopRequest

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


def spin_low_latency(node: Node, stop: Optional[StopRequest] = None) -> None:
    """Spin ``node`` on an EventsExecutor until its context shuts down or ``stop`` is set."""
    gc.collect()
    gc.freeze()        # what exists now is never collected: collections scan only new objects
    executor = EventsExecutor(context=node.context)
    _spin(executor, node, stop)


def _spin(executor: Executor, node: Node, stop: Optional[StopRequest]) -> None:
    executor.add_node(node)
    try:
        while node.context.ok() and not (stop is not None and stop.requested):
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
    finally:
        executor.remove_node(node)
        executor.shutdown()


def run_node(make_node: Callable[[], Node], logger_name: str,
             args: Optional[list[str]] = None, *, low_latency: bool = False) -> int:
    """Init rclpy, build the node, spin it until shutdown or Ctrl-C; the process exit status.

    ``low_latency`` spins with :func:`spin_low_latency`, otherwise on a SingleThreadedExecutor.
    """
    with StopRequest() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = make_node()
        except AeroSysidError as exc:
            return startup_failed(logger_name, exc)
        try:
            if low_latency:
                spin_low_latency(node, stop)
            else:
                _spin(SingleThreadedExecutor(context=node.context), node, stop)
        except ExternalShutdownException:
            pass
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return 0
