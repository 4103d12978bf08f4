"""Benchmarks behind ``aero-sysid bench``: every figure measured against its alternative.

One module per figure group (:mod:`.evaluation`, :mod:`.replay`, :mod:`.node_latency`,
:mod:`.training`, :mod:`.memory`, :mod:`.scaling`), the results table in :mod:`.results` and the
run order in :mod:`.suite`. Nothing here imports rclpy at module level; the DDS processes
(:mod:`.relay_node`, :mod:`.latency_driver`) import it when they start.

The figures are one-core figures: BLAS thread pools are limited to one thread here, before numpy
is first imported (when it already was, the caller's setting stands), and torch is set to one
thread wherever it is used.
"""

import os

for _name in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_name, '1')
