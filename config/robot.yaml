# Robot description of the GAANet two-segment TDCR (Xu, Song, Chu; ../shared/seeds/000_*).
# SI units throughout: m, kg, N, Pa, rad, s. This one file feeds the physics twin, the CAN and mocap
# nodes, the PRBM baseline and GAANet's geometric loss (L_p, L_d). Validate: `tdcr config check`.
name: gaanet-tdcr-v1

# Frame convention: tdcr_base has its origin at the centre of the base disk, z along the undeformed
# backbone. The robot hangs from its base (as a payload at the tip stays a tension load), so gravity
# points along +z in tdcr_base.
frames:
  base: tdcr_base
  mocap_world: mocap_world
gravity: [0.0, 0.0, 9.81]

# Paper Sec. III: two segments of 135 mm, printed in TPU 95A, backbone diameter varying between 4 mm
# and 12 mm inside each subsegment. A disk sits at the end of every subsegment and carries the tendon
# holes; the last disk of a segment is where that segment's tendons are knotted.
segments:
  - name: proximal
    length: 0.135
    subsegments: 5
    disk_mass: 0.0015        # kg per disk (printed TPU disk, 24 mm diameter, 3 mm thick)
    disk_thickness: 0.003
  - name: distal
    length: 0.135
    subsegments: 5
    disk_mass: 0.0015
    disk_thickness: 0.003

# Diameter along one subsegment, as (fraction of the subsegment length, diameter [m]) knots of a
# piecewise-linear profile: thick (12 mm) at the disks, necked (4 mm) between them.
backbone_profile:
  - [0.0, 0.012]
  - [0.5, 0.004]
  - [1.0, 0.012]

# Printed TPU 95A. The datasheet tensile modulus is ~26 MPa; printed, high-infill parts measure
# tens of MPa depending on infill, print direction and strain rate, so E is a calibration parameter
# (PRBM fits it). The twin uses 70 MPa (bending modulus of a 100 %-infill print, upper end of the
# range): with it the paper's tension range (peaks ~4.4 N) bends the proximal segment of a C-shape up
# to ~105 deg and a distal segment ~50-60 deg (docs/twin.md); 40 MPa would coil the robot past 180 deg.
material:
  name: TPU 95A
  youngs_modulus: 7.0e7      # Pa
  poisson_ratio: 0.45
  density: 1210.0            # kg/m^3

# Six tendons (braided Spectra line), three per segment, 120 degrees apart. Angles are measured in
# the base x-y plane from +x. `segment` is the index of the segment whose end disk the tendon is
# knotted to; distal tendons run through the proximal disks too and load the proximal segment.
tendons:
  pitch_radius: 0.008        # m, distance of the tendon holes from the backbone axis
  friction_coefficient: 0.05 # capstan friction per disk hole (0 disables friction)
  routing:
    - {name: p1, segment: 0, angle_deg: 0.0}
    - {name: p2, segment: 0, angle_deg: 120.0}
    - {name: p3, segment: 0, angle_deg: 240.0}
    - {name: d1, segment: 1, angle_deg: 60.0}
    - {name: d2, segment: 1, angle_deg: 180.0}
    - {name: d3, segment: 1, angle_deg: 300.0}

# Maxon EC-max 22 motors on EPOS4-class CANopen drives, one per tendon, in tendon order.
actuators:
  spool_radius: 0.006        # m
  gear_ratio: 29.0           # motor turns per spool turn (GP 22 planetary head)
  encoder_increments: 512    # increments per motor turn (128 CPT MR encoder, x4 quadrature)
  torque_constant: 0.0109    # N m / A
  max_current: 1.0           # A
  travel_min: -0.015         # m of tendon pulled in (negative: released beyond the zero point; the
                             # antagonists pay out up to ~9.3 mm at the 4.4 N C peaks, docs/twin.md)
  travel_max: 0.030
  tendon_stiffness: 600.0    # N/m, effective series stiffness of tendon + structure (emulator)
  heartbeat_period: 0.1      # s, producer heartbeat the drives are configured to send
  drives:
    - {tendon: p1, node_id: 1}
    - {tendon: p2, node_id: 2}
    - {tendon: p3, node_id: 3}
    - {tendon: d1, node_id: 4}
    - {tendon: d2, node_id: 5}
    - {tendon: d3, node_id: 6}

# FSSM load cells behind a CAN DAQ that broadcasts all six channels per sample (see the DBC).
loadcells:
  dbc: loadcell.dbc          # relative to this file
  rate: 240.0                # Hz, DAQ sample rate
  range: 10.0                # N, full scale of the cells
  noise_std: 0.01            # N, white noise of one sample
  resolution: 0.001          # N per count
  stale_timeout: 0.05        # s without a sample before the data is called stale
  channels:
    - {tendon: p1, gain: 0.001, offset: 0.0}
    - {tendon: p2, gain: 0.001, offset: 0.0}
    - {tendon: p3, gain: 0.001, offset: 0.0}
    - {tendon: d1, gain: 0.001, offset: 0.0}
    - {tendon: d2, gain: 0.001, offset: 0.0}
    - {tendon: d3, gain: 0.001, offset: 0.0}

limits:
  tension_max: 4.9           # N; paper Sec. III: tensions range 0-4.9 N. Above it all drives halt.
  tension_min: 0.0

# OptiTrack Motive, four Flex13 cameras at 120 Hz, +-0.2 mm.
mocap:
  rate: 120.0
  noise_std: 0.0002          # m
  occlusion_probability: 0.002  # per frame and rigid body, in the emulator
  occlusion_frames: 6        # frames an occlusion lasts, in the emulator
  # Each tip's rigid body: markers [m] relative to its pivot (three 8 mm from it, 120 deg apart), their size.
  rigid_bodies:
    proximal:
      name: tdcr_proximal_tip
      id: 1
      markers: [[0.008, 0.0, 0.0], [-0.004, 0.0069282, 0.0], [-0.004, -0.0069282, 0.0]]
      marker_diameter: 0.012
    distal:
      name: tdcr_distal_tip
      id: 2
      markers: [[0.008, 0.0, 0.0], [-0.004, 0.0069282, 0.0], [-0.004, -0.0069282, 0.0]]
      marker_diameter: 0.012
  # mocap_world -> tdcr_base as p_base = R p_world + t. Motive is y-up; the base hangs 0.5 m above
  # the floor origin with z down (z_base = -y_world, x_base = x_world). Written by `tdcr mocap calibrate`.
  world_to_base:
    translation: [0.0, 0.0, 0.5]
    rotation_xyzw: [-0.7071067811865476, 0.0, 0.0, 0.7071067811865476]
  # Calibration markers on the base mount, positions in tdcr_base [m] (three on the base plate, 120 deg
  # apart at 40 mm radius, one on a 30 mm post so the set is not planar). Motive streams them as the
  # marker set `marker_set`, markers in this order; `tdcr mocap calibrate` fits world_to_base to them.
  base_markers:
    marker_set: tdcr_base
    markers:
      - {name: base_1, position: [0.040, 0.0, -0.005]}
      - {name: base_2, position: [-0.020, 0.034641, -0.005]}
      - {name: base_3, position: [-0.020, -0.034641, -0.005]}
      - {name: base_post, position: [0.0, 0.040, -0.035]}

topics:
  tension: /tdcr/tendon/tension
  motor_state: /tdcr/motor/state
  motor_command: /tdcr/motor/command
  mocap_tips: /tdcr/mocap/tips
  sync_tension: /tdcr/sync/tension
  estimate_tips: /tdcr/estimate/tips
  estimate_markers: /tdcr/estimate/markers
  estimate_error: /tdcr/estimate/error
  estimate_backbone: /tdcr/estimate/backbone
  trial_event: /tdcr/trial/event
  diagnostics: /diagnostics

services:   # std_srvs/Trigger (docs/can.md): the motor driver's operator calls and the load-cell tare
  motor_enable: /tdcr/motor/enable
  motor_disable: /tdcr/motor/disable
  motor_halt: /tdcr/motor/halt
  motor_recover: /tdcr/motor/recover
  motor_set_zero: /tdcr/motor/set_zero
  tendon_tare: /tdcr/tendon/tare
