# The emulated rig in the real robot's process layout: the motor driver and the load-cell node are
# processes of their own (as on the robot, config/rigs/real.yaml), and the emulated devices (six CiA 402
# drives, the load-cell DAQ, the digital twin, the emulated Motive) are a third process (`sim_rig`).
# The CAN bus between them is `tdcr_loopback`: a frame hub on 127.0.0.1 (TCP), so it crosses processes
# and never leaves the machine (docs/can.md, "Cross-process CAN"). Against real.yaml only the
# interface/channel and Motive's addresses differ.
emulated: true
layout: separate
can:
  interface: tdcr_loopback
  channel: 127.0.0.1:29536
  bitrate: 1000000
mocap:
  server_address: 127.0.0.1
  local_address: 127.0.0.1
  multicast: false
  multicast_group: 239.255.42.99
  command_port: 1510
  data_port: 1511

# As on the robot (config/rigs/real.yaml): the same live view and command watchdog.
live_view:
  enabled: true
  host: 127.0.0.1
  port: 8765
command_watchdog:
  timeout: 0.25
  release_tension: 0.3
  ramp_time: 0.5

# SCHED_FIFO priorities of the sensor path's processes (tdcr.rig.RealtimeSettings, docs/timing.md): as
# on the robot (config/rigs/real.yaml), plus the emulated devices above them, as hardware keeps its own time.
realtime:
  sim_rig: 60
  loadcell: 55
  motor_driver: 45
  mocap: 45
  estimator: 50
