"""Motion capture: NatNet 4.x codec and client, tip tracking, clock sync, emulated Motive, calibration."""
