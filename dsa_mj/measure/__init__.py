"""The measurement toolkit, one job per module (none imports mujoco, the simulated rig or the loop):

* :mod:`.excitation` -- the periodic multisine on the FFT grid of one period (``Lines``, ``multisine``)
* :mod:`.frf`        -- frequency responses from records (``periodic_frf``, ``noise_floor``, ``welch_frf``)
* :mod:`.fit`        -- models fitted to FRFs (``fit_frf``, ``fit_second_order_fine``, ``fit_mass_line``...)
* :mod:`.spectra`    -- Welch PSD, band power, the fraction of the power below a frequency
* :mod:`.timedomain` -- settling and positioning time, peak-to-peak, ``within`` a band
* :mod:`.checks`     -- the input checks they share
"""
