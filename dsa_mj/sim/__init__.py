"""The simulated rig: the MuJoCo plant, the linear rig, friction, disturbances, the replayed force."""
