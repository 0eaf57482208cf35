"""The digital twin: parameters fitted to an identification, the twin check, the unexplained force."""

#: the moves on the rig and the trials on the twin a twin check averages by default (a spread needs
#: two); here, not in twin.check, so that the command line reads it without numpy
DEFAULT_TWIN_TRIALS = 4
