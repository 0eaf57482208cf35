"""Examples to copy: each runs as ``python -m examples.NAME`` and is run by the tests."""
