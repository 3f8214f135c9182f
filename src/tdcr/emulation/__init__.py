"""Emulated rig devices: CiA 402 drives, the load-cell DAQ, and the EmulatedRig that runs them with the twin."""
