"""The bytes the estimator node and its latency benchmark put on the wire, read back by rclpy.

The node publishes its arrays as CDR bytes written without message objects and the benchmark
driver publishes pre-serialised state messages; the truth for both is rclpy's own deserialiser
(the one every ROS 2 Python subscriber uses) and the numbers the bytes were made from.
"""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from aero_sysid.benchmarks.state_sequence import (
    CONTROL_NAMES,
    MESSAGE_KINDS,
    serialised_messages,
    synthetic_flight,
)
from aero_sysid.messages.arrays import decode
from aero_sysid.messages.bagio import array_serialiser
from aero_sysid.messages.records import NS_PER_S
from aero_sysid.nodes.state_input import STATE_TYPES

ROWS = ('CL', 'CD', 'Cm')
COLS = ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')


@pytest.mark.parametrize('cols', [None, COLS])
def test_array_bytes_are_the_labelled_array_rclpy_reads(cols):
    serialiser = array_serialiser(ROWS, cols)
    rng = np.random.default_rng(4)
    for _ in range(5):
        values = rng.normal(size=(3,) if cols is None else (3, 5)) * 10.0 ** rng.integers(-9, 9)
        back = decode(deserialize_message(serialiser(values), Float64MultiArray))
        assert back.rows == ROWS and back.cols == cols
        assert np.array_equal(back.values, values)


def test_benchmark_state_bytes_carry_the_sequence():
    seq = synthetic_flight(20, 100.0)
    for i, messages in enumerate(serialised_messages(seq)):
        odom, controls, imu = (deserialize_message(data, STATE_TYPES[kind])
                               for kind, data in zip(MESSAGE_KINDS, messages))
        stamp = divmod(int(seq.stamps_ns[i]), NS_PER_S)
        for msg in (odom, controls, imu):
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == stamp
        q = odom.pose.pose.orientation
        assert [q.x, q.y, q.z, q.w] == seq.orientation[i].tolist()
        assert odom.pose.pose.position.z == seq.altitude[i]
        v = odom.twist.twist.linear
        assert [v.x, v.y, v.z] == seq.velocity[i].tolist()
        assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
        assert list(controls.name) == list(CONTROL_NAMES)
        assert list(controls.position) == seq.controls[i].tolist()
        w, a = imu.angular_velocity, imu.linear_acceleration
        assert [w.x, w.y, w.z] == seq.angular_velocity[i].tolist()
        assert [a.x, a.y, a.z] == seq.specific_force[i].tolist()
        assert imu.orientation_covariance[0] == -1.0
