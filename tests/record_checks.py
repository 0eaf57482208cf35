"""What tests of recordings compare: read back in SI, a recorded channel equals what was appended
to the rounding of its display scale.

The recording holds display units (nm, um, mm: SI x an exact power of ten, dsa_mj.record.channels);
reading back divides by the scale: one multiplication and one division, each rounded to half an
ulp, hence :data:`ROUND_TRIP_REL`.
"""

from __future__ import annotations

import numpy as np

ROUND_TRIP_REL = 1e-15


def assert_si(got, want, err_msg="") -> None:
    """The read-back SI values equal what was appended, to the rounding of the display scale (NaN
    where the other is NaN)."""
    np.testing.assert_allclose(got, want, rtol=ROUND_TRIP_REL, atol=0, equal_nan=True, err_msg=str(err_msg))
