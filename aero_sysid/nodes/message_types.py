"""rclpy message classes from type names, and rosbags ↔ rclpy message conversion.

A type name is the rosbag2 form ``pkg/msg/Name``; the class is imported from the ROS 2 Python
package ``pkg.msg``. Conversion goes through CDR bytes, which both libraries read and write.
"""

import importlib
import re
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from aero_sysid.errors import AeroSysidError
from aero_sysid.messages.arrays import MessageTypes
from aero_sysid.messages.bagio import TYPESTORE

_PACKAGE = re.compile(r'[a-z][a-z0-9_]*')     # ROS package names (REP 144)
_MESSAGE = re.compile(r'[A-Z][A-Za-z0-9]*')    # ROS message names


class MessageTypeError(AeroSysidError):
    """A message type name cannot be imported as an rclpy message class."""


def message_class(type_name: str) -> type:
    """Return the rclpy class of ``pkg/msg/Name`` (also accepts ``pkg/Name``).

    The name comes from a bag or the graph, so it is data: only a ``<package>.msg`` module is
    imported, and only a generated ROS message class is returned.
    """
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not _PACKAGE.fullmatch(parts[0]) or parts[1] != 'msg' \
            or not _MESSAGE.fullmatch(parts[2]):
        raise MessageTypeError(f'{type_name!r} is not a message type name (pkg/msg/Name)')
    package, kind, name = parts
    try:
        module = importlib.import_module(f'{package}.{kind}')
        cls = getattr(module, name)
    except (ImportError, AttributeError):
        raise MessageTypeError(f'message type {type_name} is not installed '
                               f'(no {package}.{kind}.{name} in this Python)') from None
    if not (isinstance(cls, type) and hasattr(cls, 'get_fields_and_field_types')
            and hasattr(type(cls), '_TYPE_SUPPORT')):
        raise MessageTypeError(f'{package}.{kind}.{name} is not a ROS message class')
    return cls


def type_name(cls: type) -> str:
    """The ``pkg/msg/Name`` name of an rclpy message class."""
    package, kind = cls.__module__.split('.')[:2]
    return f'{package}/{kind}/{cls.__name__}'


def to_rclpy(msg: Any) -> Any:
    """Convert a rosbags typestore message to the equivalent rclpy message."""
    raw = TYPESTORE.serialize_cdr(msg, msg.__msgtype__)
    return deserialize_message(bytes(raw), message_class(msg.__msgtype__))


def from_rclpy(msg: Any) -> Any:
    """Convert an rclpy message to the equivalent rosbags typestore message."""
    return TYPESTORE.deserialize_cdr(serialize_message(msg), type_name(type(msg)))


def rclpy_types() -> MessageTypes:
    """The std_msgs array classes of the ROS 2 Python message packages."""
    def array(layout: Any, data: np.ndarray) -> Any:
        msg = Float64MultiArray(layout=layout)
        msg.data = data.tolist()
        return msg

    return MessageTypes(array, MultiArrayLayout, MultiArrayDimension)
