"""What the two benchmark driver processes share: phases, their own rclpy graph, the result file.

rclpy is imported when a :class:`DriverGraph` is built, so a driver's ``--help`` needs no ROS.
"""

import json
from pathlib import Path
import time
from typing import Any, Callable


def parse_phases(text: str) -> list[tuple[float, int]]:
    """``rate_hz:count,...`` (e.g. ``100:1000,500:5000``) as [(rate Hz, message count)]."""
    phases = []
    for item in text.split(','):
        rate, count = item.split(':')
        phases.append((float(rate), int(count)))
    return phases


class DriverGraph:
    """A private rclpy context holding one node ``name`` spun by an ``executor_class``.

    Signal handlers are not installed (the benchmark stops a driver by its own deadlines);
    :meth:`close` shuts the executor, the node and the context down.
    """

    def __init__(self, name: str, executor_class: Callable[..., Any]) -> None:
        import rclpy
        from rclpy.context import Context

        self.context = Context()
        rclpy.init(context=self.context,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = executor_class(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, deadline: float) -> None:
        """Dispatch callbacks until ``time.perf_counter()`` reaches ``deadline`` (s)."""
        while (wait := deadline - time.perf_counter()) > 0:
            self.executor.spin_once(timeout_sec=wait)

    def close(self) -> None:
        """Shut the executor, the node and the context down."""
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def write_result(out: Path, result: dict[str, Any], status: int) -> int:
    """Write ``result`` as JSON to ``out``; return the driver's exit ``status``."""
    out.write_text(json.dumps(result, indent=1))
    return status
