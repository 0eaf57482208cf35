"""What every command runs inside: interrupts, run folders, provenance, progress, user errors, files."""
