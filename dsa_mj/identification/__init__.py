"""Identification of a rig (simulated or lab) through the Rig interface only (DESIGN section 9)."""
