"""Identification of a rig (simulated or lab) through the Rig interface only (docs/design.md §9).

    from dsa_mj.identification.sequence import IdentificationPlan, identify_rig
    from dsa_mj.twin.calibrate import calibrate

    ident = identify_rig(rig, prior, IdentificationPlan.full(), arm=True, progress=print)
    cal = calibrate(ident)               # RigParams + estimates + what kept its prior
    cal.write("runs/calibrate")          # calibrated.toml (+ friction_map.npz) for --config

Modules, one job each (the multisines, the FRF estimator and the fits they use are dsa_mj/measure's):

* :mod:`.session`     -- bounded, guarded, interruptible moves through run_loop (RigView, Envelope)
* :mod:`.controllers` -- the loop controllers that inject known signals (FineHold, CarriageTracker)
* :mod:`.fine`        -- u_f -> x_f in closed loop, k, c, K_af; the fine loop's sensitivity
* :mod:`.coarse`      -- u_c -> x_c sliding and at rest; K_ac, the frame mode, the contact
* :mod:`.floor`       -- both actuators at 0 V: floor model, the heads' noise
* :mod:`.friction`    -- friction along the rail from the motor force; breakaway starts
* :mod:`.adequacy`    -- does each fit explain its data: its residual against the measurement's noise
* :mod:`.sequence`    -- all of it in order, stopping cleanly on the first failed move
* :mod:`.simulated`   -- on the simulated plant itself, not through the Rig interface: the open-loop
  record, network-analyser FRFs (ground truth), the push test
"""
