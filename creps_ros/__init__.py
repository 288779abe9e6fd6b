"""creps_ros: Constrained Relative Entropy Policy Search for safe flipper control.

Layers (imports point downwards only): ``nodes`` (rclpy adapters) -> ``bag``,
``perception``, ``sim`` -> ``core`` (numpy/scipy only).

Importing the package limits OpenBLAS to one thread unless ``OPENBLAS_NUM_THREADS`` is
already set (it only takes effect if numpy is not imported yet, as in every node and
command of the package). Its matrices are small (N x a few columns) and its processes
share the cores with simulation workers; there a multi-threaded BLAS spins for cores
that are busy: one CREPS dual at N = 1000 took 36 ms instead of 1.5 ms with both cores
loaded (``python -m creps_ros.bench.dual_solve``).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
