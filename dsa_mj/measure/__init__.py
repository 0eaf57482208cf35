"""The measurement toolkit, one job per module: the periodic multisine on the FFT grid of one period,
frequency responses from records, every model fit, spectra, time-domain metrics.

* :mod:`.excitation` -- ``Lines`` (the excited lines of one period), ``multisine``, ``tiled``
* :mod:`.frf`        -- ``periodic_frf`` (H at the lines, standard error, coherence), ``noise_floor``,
  ``welch_frf`` (H1 of a random excitation); ``Frf``
* :mod:`.fit`        -- ``fit_frf`` (with standard errors), the paper's fits of (2) and (7),
  ``resonance_frequency``, ``zoh_response``
* :mod:`.adequacy`   -- does a model explain the data: an FRF fit's chi-square, lines above a model
  PSD, equal variances across segments (``Check``, ``FALSE_ALARM``)
* :mod:`.spectra`    -- Welch PSD, band power, the fraction of the power below a frequency
* :mod:`.timedomain` -- settling and positioning time, peak-to-peak, ``within`` a band
* :mod:`.checks`     -- the input checks they share

None of it imports mujoco, the simulated rig or the loop: it works on any record (dsa_mj.FLOORS).
"""
