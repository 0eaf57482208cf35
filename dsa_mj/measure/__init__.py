"""The measurement toolkit: excitation, frequency responses, fits, spectra and time-domain metrics."""
