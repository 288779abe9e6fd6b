"""The hand-made reference policies of the default model (config/sim.yaml).

Derived by experiment with the default model and kept only where the outcome held with
margin over seeds 0-2 (docs/simulator.md); ``test/sim/test_reference_policies.py`` pins
their outcomes. omega = (front pitch gain, front height gain, front bias, rear pitch gain,
rear height gain, rear bias), as in ``creps_ros.core.flipper_policy``."""

from __future__ import annotations

import numpy as np

#: Flat flippers: the tips hit the pallet face and the robot stalls there.
FLAT = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
#: Front pair raised 0.5 rad plus 3 rad/m of the height ahead; rear pair flat: climbs,
#: crosses and drives down the far edge (peak tilt ~21 deg, peak hit ~22 m/s^2).
CLIMB = np.array([0.0, 3.0, 0.5, 0.0, 0.0, 0.0])
#: Strong positive pitch feedback on both pairs: as the nose rises both pairs rise further,
#: the rear support is gone and the robot flips over backwards (tilt ~100 deg).
AGGRESSIVE = np.array([-3.0, 0.0, 0.6, -3.0, 0.0, 0.0])
