"""Faulty flight-data messages shared by the sampler, serialised-input and estimator tests.

``stream`` gives good messages of the analytic flight at 100 Hz; ``CASES`` maps each rejection
reason to the faults that trigger it; ``fuzz_message`` makes a message with at least one defect.
"""

import math
from types import SimpleNamespace

from flight_messages import AnalyticFlight, controls, imu, NS, odom

STEP = 10_000_000  # 100 Hz, every stream stamped together
FLIGHT = AnalyticFlight()
KINDS = ('imu', 'odom', 'controls')


def stream(n: int, faults=None, start: int = NS, kinds=KINDS):
    """Good (kind, msg) pairs at n stamps, IMU first; ``faults[(k, kind)]`` replaces them."""
    faults = faults or {}
    out = []
    for k in range(n):
        t_ns = start + k * STEP
        for kind in kinds:
            if (k, kind) in faults:
                out += [(kind, m) for m in faults[(k, kind)](t_ns)]
            else:
                out.append((kind, FLIGHT.message(kind, t_ns)))
    return out


def good(kind):
    return lambda t_ns: [FLIGHT.message(kind, t_ns)]


def nan_imu(t_ns):
    return [imu(t_ns, [0.0, 0.0, 0.0], [0.0, math.nan, 9.8])]


def with_stamp(kind, sec, nanosec):
    def make(t_ns):
        msg = FLIGHT.message(kind, t_ns)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return [msg]
    return make


def odom_velocity(velocity_flu, orientation=(0.0, 0.0, 0.0, 1.0)):
    return lambda t_ns: [odom(t_ns, velocity_flu, 150.0, orientation)]


# reason -> (faults injected at sample 30 (and 31), expected count, config overrides)
CASES = {
    'nan': ({(30, 'imu'): nan_imu,
             (31, 'odom'): odom_velocity([math.inf, 0.0, 0.0])}, 2, {}),
    'zero_stamp': ({(30, 'imu'): with_stamp('imu', 0, 0)}, 1, {}),
    'bad_stamp': ({(30, 'odom'): with_stamp('odom', 5, 2_000_000_000)}, 1, {}),
    'out_of_order': ({(30, 'odom'): lambda t: [FLIGHT.message('odom', t),
                                               FLIGHT.message('odom', t - 5 * STEP)]}, 1, {}),
    'duplicate': ({(30, 'controls'): lambda t: [FLIGHT.message('controls', t)] * 2}, 1, {}),
    'future': ({(30, 'imu'): lambda t: [FLIGHT.message('imu', t + 6 * NS),
                                        FLIGHT.message('imu', t)]}, 1, {}),
    'joint_mismatch': ({(30, 'controls'): lambda t: [
        controls(t, ['elevator', 'throttle'], [0.1])]}, 1, {}),
    'missing_control': ({(30, 'controls'): lambda t: [
        controls(t, ['aileron', 'throttle'], [0.1, 0.5])]}, 1, {}),
    'zero_quaternion': ({(30, 'odom'): odom_velocity([24.0, 0.0, -2.0], (0, 0, 0, 0))}, 1, {}),
    'low_airspeed': ({(30, 'odom'): odom_velocity([3.0, 0.0, 0.0])}, 1, {}),
    'alpha_limit': ({(30, 'odom'): odom_velocity([10.0, 0.0, -15.0])}, 1, {}),
    'beta_limit': ({(30, 'odom'): odom_velocity([20.0, 15.0, 0.0])}, 1, {}),
    'low_dynamic_pressure': ({(30, 'odom'): odom_velocity([10.0, 0.0, 0.0])}, 1,
                             {'min_dynamic_pressure': 100.0}),
    'malformed': ({(30, 'imu'): lambda t: [SimpleNamespace(header=None)],
                   (31, 'odom'): lambda t: [SimpleNamespace()]}, 2, {}),
    'stale': ({(k, 'odom'): lambda t: [] for k in range(30, 50)}, 20, {}),
}


GARBAGE = [math.nan, math.inf, -math.inf, None, 'x', 1e308, -1e308, 1e200, 2 ** 70, -3, [],
           [1.0, 2.0], object(), True, 0, -0.0]


def fuzz_message(kind, t_ns, rng):
    """A message of ``kind`` near ``t_ns`` with at least one defect (garbage or bad stamp)."""
    def g():
        return GARBAGE[rng.integers(len(GARBAGE))]

    def num():
        return g() if rng.uniform() < 0.3 else float(rng.normal(0, 50))

    def vec():
        return SimpleNamespace(x=num(), y=num(), z=num()) if rng.uniform() > 0.05 else g()

    sec = int(t_ns // NS) + int(rng.integers(-3, 8)) if rng.uniform() < 0.8 else g()
    nsec = int(rng.integers(0, NS)) if rng.uniform() < 0.9 else int(rng.integers(-NS, 3 * NS))
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nsec))
    if kind == 'imu':
        msg = SimpleNamespace(header=header, angular_velocity=vec(), linear_acceleration=vec())
    elif kind == 'odom':
        pose = SimpleNamespace(position=SimpleNamespace(z=num()),
                               orientation=SimpleNamespace(x=num(), y=num(), z=num(), w=num()))
        msg = SimpleNamespace(header=header, pose=SimpleNamespace(pose=pose),
                              twist=SimpleNamespace(twist=SimpleNamespace(linear=vec())))
    else:
        names = list(rng.choice(['elevator', 'throttle', 'aileron', 'flap', '', 'elevator'],
                                size=rng.integers(0, 5)))
        positions = [num() for _ in range(len(names) + int(rng.integers(-1, 2)))]
        msg = SimpleNamespace(header=header, name=names if rng.uniform() > 0.05 else g(),
                              position=positions if rng.uniform() > 0.05 else g())
    # Guarantee a defect: corrupt one used field outright.
    if kind == 'controls':
        msg.position = [math.nan] * len(msg.name) if isinstance(msg.name, list) else None
    elif kind == 'imu' and isinstance(msg.linear_acceleration, SimpleNamespace):
        msg.linear_acceleration.x = math.nan
    elif kind == 'odom':
        msg.pose.pose.orientation.w = math.nan
    return msg
