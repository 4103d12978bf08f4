"""A flooded estimator keeps its memory bounded (drops, never queues); Ctrl-C ends it quietly.

The flood is 10 000 state messages/s (imu, odom, controls at 3 333 Hz each: more than 10x the
shipped 100 Hz of every topic), sent as CDR bytes with current stamps for 8 s. Before the fix
rclpy's EventsExecutor queued an event per message the node could not keep up with: the
resident set grew by about 1 MB/s for as long as the flood lasted.
"""

import signal
import subprocess
import time

from nav_msgs.msg import Odometry
import numpy as np
import pytest
from sensor_msgs.msg import Imu, JointState

from aero_sysid.identification.checkpoint import save_model
from aero_sysid.messages.bagio import TYPESTORE
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig

from flight_messages import AnalyticFlight
from model_factories import fitted_model
from ros_helpers import GraphProbe, interrupt, REPO, rss_mb, start_estimator, wait_for

pytestmark = pytest.mark.ros

VEHICLE = load_vehicle(REPO / 'config' / 'rpv.yaml')
FLIGHT = AnalyticFlight()
NS = 1_000_000_000
KINDS = {'imu': Imu, 'odom': Odometry, 'controls': JointState}
RATE_HZ = 3333.0            # per topic
FLOOD_S = 8.0
# Resident-set growth allowed between 2 s into the flood and its end. Measured after the fix:
# 0.2-1.2 MB (allocator warm-up); before it: 6 MB (1 MB/s). The README's bound is 20 MB.
GROWTH_MB = 3.0


def test_an_estimator_flooded_at_10x_its_rates_keeps_its_memory_bounded(tmp_path):
    sampler = CoefficientSampler(VEHICLE, SamplerConfig(with_coefficients=False))
    x = np.stack([s.inputs for k in range(400) for kind in KINDS
                  for s in sampler.add(kind, FLIGHT.message(kind, NS + k * 10**7))])
    model = tmp_path / 'model.pt'
    save_model(fitted_model(sampler.input_names, ('CL', 'CD', 'Cm'), x), model)
    estimator, name = start_estimator(tmp_path, VEHICLE.to_parameters(), model)
    probe = GraphProbe()
    pubs = {k: probe.node.create_publisher(cls, k, 10) for k, cls in KINDS.items()}
    templates = {k: FLIGHT.message(k, NS) for k in KINDS}
    raw = {k: bytearray(TYPESTORE.serialize_cdr(m, m.__msgtype__)) for k, m in templates.items()}
    baseline = flooded = None   # RSS, MB
    try:
        assert wait_for(lambda: probe.node_ready(name), 20), 'estimator never appeared'
        assert wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 5)
        start_s = time.monotonic()
        due = start_s
        while (now := time.monotonic()) - start_s < FLOOD_S + 0.5:
            while due <= now:                  # every message due by now: the rate holds
                sec, nanosec = divmod(time.time_ns(), NS)
                for kind, data in raw.items():   # header.stamp: the first 8 bytes after CDR's 4
                    data[4:8], data[8:12] = sec.to_bytes(4, 'little'), nanosec.to_bytes(4,
                                                                                         'little')
                    pubs[kind].publish(bytes(data))
                due += 1.0 / RATE_HZ
            if baseline is None and now - start_s > 2.0:
                baseline = rss_mb(estimator.pid)
            if flooded is None and now - start_s > FLOOD_S:
                flooded = rss_mb(estimator.pid)
                estimator.send_signal(signal.SIGINT)   # Ctrl-C in mid-flood: quiet, exit 0
            time.sleep(0.0002)
    finally:
        if flooded is None:      # failed before the Ctrl-C: interrupt it now
            interrupt(estimator)
        probe.close()
    try:
        _, err = estimator.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        estimator.kill()
        _, err = estimator.communicate()
    code = estimator.returncode
    assert code == 0 and 'Traceback' not in err and 'Exception in' not in err, err
    assert baseline is not None and flooded is not None
    assert flooded - baseline < GROWTH_MB, (baseline, flooded)
