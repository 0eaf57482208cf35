"""The full controller on the full MuJoCo rig (floor vibration, friction, 1.25 nm interferometer)
holds the lens at rest to the paper's static precision (Sec. 5.2: +-2.5 nm), over a short horizon."""

from __future__ import annotations

import numpy as np
import pytest

from dsa_mj.control.dsa import DSAController
from dsa_mj.loop import run_loop
from dsa_mj.sim.plant import Plant
from dsa_mj.trajectory.moves import minimum_jerk


@pytest.mark.parametrize("seed", [0, 1])
def test_static_precision_at_rest_on_the_plant(seed, params, design, limits):
    # the reference sits at 20 mm (its move starts long after the record ends)
    hold = minimum_jerk(distance_m=0.01, duration_s=0.5, t0_s=10.0, start_m=0.02)
    res = run_loop(Plant(params, seed=seed), DSAController(design), hold, 0.08, limits)
    assert res.completed
    settled = slice(int(0.02 * params.fs_hz), None)  # 20 ms for the loops to settle from reset
    e = res["e"][settled]  # r - x_f as the interferometer measures it
    assert np.max(np.abs(e)) <= 2.5e-9 + 1e-15  # within +-2 LSB of 1.25 nm
    true_error = res["r"][settled] - res["x_f"][settled]
    assert np.max(np.abs(true_error)) < 2.5e-9
    # the floor moves the open-loop lens by ~+-130 nm: the loop removes > 98 % of it
    assert np.std(true_error) < 1e-9
