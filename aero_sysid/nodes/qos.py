"""Quality-of-service profiles of the aero_sysid topics (one place, so every node agrees).

State topics (``imu``, ``odom``, ``controls``, ``air_velocity``, ``thrust``) are subscribed best
effort: that matches sensor drivers publishing with the sensor-data profile and also accepts
reliable publishers. The depth of 50 holds 0.25-0.5 s of a 100-200 Hz stream, enough to ride out
a model hot-swap or a slow callback without losing samples. Outputs are reliable so a controller
sees every estimate; the ``samples`` queue is deep because the trainer drains it between training
steps; the ``model`` topic is latched (transient local, depth 1) so a late estimator still gets
the current model.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
SAMPLES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
MODEL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
