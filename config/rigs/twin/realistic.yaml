# Twin profile "realistic": the emulated rig is an AS-BUILT printed robot drawn (seed below) around
# config/robot.yaml, with the physics a printed TPU TDCR shows and the CAD does not. Every number is a
# physical estimate with its source in docs/twin.md ("Realistic profile"); none was tuned to make a
# model win. The draw is ground truth: it is written into each bag's metadata (custom_data
# "tdcr.asbuilt") and must never be read by anything that models the robot (test/physics/test_isolation.py).
name: realistic
seed: 11                       # which as-built robot (the same seed is the same robot)
spread:                        # one standard deviation of the manufacturing spread (normal draws)
  youngs_modulus_rel: 0.15     # per segment: printed TPU modulus varies with layer adhesion / infill
  segment_length_m: 0.0008     # per segment: printed length and disk seating
  disk_mass_rel: 0.05          # per segment
  pitch_radius_m: 0.00025      # per tendon: FDM hole position tolerance (+-0.2-0.3 mm)
  hole_angle_deg: 1.5          # per tendon: hole position around the disk (0.2 mm at 8 mm)
  mount_tilt_deg: 0.8          # base mount: tilt of the clamped backbone about x and y
  mount_yaw_deg: 1.5           # base mount: rotation about the axis
  mount_offset_m: 0.0008       # base mount: x, y, z offset of the clamp
  tendon_stiffness_rel: 0.15   # per tendon: knot seating, line length
  loadcell_gain_rel: 0.01      # per cell: calibration error of the gain (1 % of reading)
  loadcell_offset_n: 0.02      # per cell: zero error after taring
  marker_offset_m: 0.0015      # per tip: rigid-body pivot vs disk centre, per axis
material:
  # Prony series of the bending modulus (E(t) = E0 (1 - sum f (1 - exp(-t / tau)))): 30 % relaxes,
  # in three decades from seconds to minutes (docs/twin.md: printed TPU relaxation literature).
  prony:
    - {fraction: 0.12, tau: 2.0}
    - {fraction: 0.10, tau: 30.0}
    - {fraction: 0.08, tau: 300.0}
friction:
  kinetic: 0.15                # capstan coefficient per hole, braided PE line on printed TPU
  static: 0.20                 # breakaway coefficient: stick-slip
  # The tendon's turn over the actuation module's guides between its load cell and the base disk
  # (converging from the spool circle to the 8 mm hole circle, then into the base plate): an estimate
  # from the module geometry (docs/twin.md, "Actuation-path friction"), the same mu as the holes. The
  # load cells measure the tension before this friction.
  actuation_wrap_deg: 45.0
loadcell_drift:
  coefficient_n_per_k: 0.005   # N per K of zero drift (0.05 % of the 10 N full scale per K)
  amplitude_k: 1.5             # K, slow room / motor-heat temperature swing
  period_s: 1800.0
tendon_path: chords
# Live rig: feed the tendons' path-length change back into the drives' springs. OFF: with it the
# antagonist spools must pay out up to ~7 mm of line at the strongest bends, beyond
# actuators.travel_min (-2 mm) of config/robot.yaml, and the emulated drives fault (docs/twin.md).
tendon_path_feedback: true
rest_between_trials_s: 10.0    # s the robot rests unloaded between two trials of a generated campaign
