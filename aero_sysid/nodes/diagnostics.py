"""Publish a node's :mod:`aero_sysid.health` statuses as ``/diagnostics`` at 1 Hz."""

from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from aero_sysid.health import Status

DIAGNOSTICS_TOPIC = '/diagnostics'


def to_message(statuses: list[Status], hardware_id: str) -> list[DiagnosticStatus]:
    """Convert plain statuses to diagnostic_msgs statuses."""
    return [DiagnosticStatus(level=bytes([s.level]), name=s.name, message=s.message,
                             hardware_id=hardware_id,
                             values=[KeyValue(key=k, value=v) for k, v in s.values.items()])
            for s in statuses]


class DiagnosticsPublisher:
    """Calls ``collect`` once per ``period_s`` and publishes the result on ``/diagnostics``."""

    def __init__(self, node: Node, collect: Callable[[], list[Status]],
                 period_s: float = 1.0) -> None:
        self._node = node
        self._collect = collect
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._timer = node.create_timer(period_s, self._publish)

    def _publish(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = to_message(self._collect(), self._node.get_fully_qualified_name())
        self._pub.publish(msg)
