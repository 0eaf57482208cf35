"""The 20 kHz blocks of the paper's controllers: tamed PID, Kalman filter, SMC, lead-lag, G_ffc,
decoupling, the DSA composition, and their fused compiled step. Never imports mujoco."""
