"""dsa-mj: a MuJoCo testbed of a low-stiffness dual stage actuator positioning to nanometres over 100 mm.

The house has floors, :data:`FLOORS`, bottom first: a module imports only from its own floor or the floors
below it (tests/test_structure.py holds the code to it; the README's "What is where" is generated from it by
docs/what_is_where.py). This package imports nothing.
"""

#: the project's layers, bottom first; each a tuple of packages or modules (dotted names). Peers on one floor
#: may import each other (never in a circle); nothing imports a higher floor.
FLOORS: tuple[tuple[str, ...], ...] = (
    ("dsa_mj.runtime",),  # what every command runs inside: interrupts, run folders, provenance, files
    ("dsa_mj.params", "dsa_mj.paper", "dsa_mj.units", "dsa_mj.rig"),  # facts, interfaces
    ("dsa_mj.kernels",),  # the compiled kernels' array layouts and their cache
    ("dsa_mj.design", "dsa_mj.measure", "dsa_mj.trajectory"),
    ("dsa_mj.control", "dsa_mj.sim"),  # the 20 kHz blocks; the simulated rig
    ("dsa_mj.loop",),
    ("hw", "dsa_mj.record", "dsa_mj.learn"),  # the lab rig's path (a Rig for the loop); recordings; ILC
    ("dsa_mj.identification",),
    ("dsa_mj.twin",),
    ("experiments",),
    ("dsa_mj.sweep",),
    ("dsa_mj.cli",),  # every command, on top
)
