"""The rig's fastest mechanical mode, from its parameters (what the physics step must resolve:
dsa_mj.params.check_consistency). No project imports: dsa_mj.params imports this."""

from __future__ import annotations

import math


def fastest_mode(rig) -> tuple[float, str]:
    """The highest undamped natural frequency of the rig's mechanics (Hz), and the keys of the
    spring that carries most of its strain energy. Absolute coordinates along x: frame (on the
    floor spring), rolling elements, carriage, lens, appendage; the rolling elements either stuck
    to the frame or sliding freely (the higher of the two counts). ``rig``: a RigParams."""
    import numpy as np  # here, not at the top: `dsa-mj --help` loads this module and no numpy

    f, c, fr = rig.fine, rig.coarse, rig.frame
    springs = (("frame.k_N_per_m, frame.m_kg", fr.k_N_per_m),
               ("coarse.k_presliding_N_per_m, coarse.m_bristle_kg", c.k_presliding_N_per_m),
               ("fine.k_N_per_m", f.k_N_per_m),
               ("fine.k_flex_N_per_m, fine.m_appendage_kg", f.k_flex_N_per_m))
    best, best_keys = 0.0, ""
    for stuck in (True, False):
        # bodies, and for each spring the two bodies it joins (-1: the ground)
        if stuck:
            masses = [fr.m_kg + c.m_bristle_kg, c.m_carriage_kg, f.m_lens_kg, f.m_appendage_kg]
            ends = ((-1, 0), (0, 1), (1, 2), (2, 3))
        else:
            masses = [fr.m_kg, c.m_bristle_kg, c.m_carriage_kg, f.m_lens_kg, f.m_appendage_kg]
            ends = ((-1, 0), (1, 2), (2, 3), (3, 4))
        n = len(masses)
        K = np.zeros((n, n))
        for (_, k), (a, b) in zip(springs, ends, strict=True):
            for i, j, s in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
                if i >= 0 and j >= 0:
                    K[i, j] += s * k
        m_isqrt = 1.0 / np.sqrt(masses)
        w2, vec = np.linalg.eigh(K * np.outer(m_isqrt, m_isqrt))
        if w2[-1] > best:
            x = vec[:, -1] * m_isqrt  # the mode shape in displacements
            energy = [k * ((x[b] if b >= 0 else 0.0) - (x[a] if a >= 0 else 0.0)) ** 2
                      for (_, k), (a, b) in zip(springs, ends, strict=True)]
            best, best_keys = float(w2[-1]), springs[int(np.argmax(energy))][0]
    return math.sqrt(best) / (2 * math.pi), best_keys
