"""The numba kernels' array layouts (one per array) and their on-disk cache."""
