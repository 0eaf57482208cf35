"""The lab rig's path: the frame protocol and its shared key, the UDP driver (a Rig for the loop), the
safety supervisor, fault injection and the rig emulator (the MuJoCo plant behind the protocol). No
command-line code."""
