"""The digital twin: parameters fitted to an identification, the twin check, the unexplained force."""
