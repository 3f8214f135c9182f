# The real robot: SocketCAN on can0 (bring it up first: `ip link set can0 up type can bitrate 1000000`)
# and OptiTrack Motive streaming NatNet from the capture PC. Set server_address to Motive's
# "Local Interface" address and local_address to this machine's address on that network.
emulated: false
layout: separate
can:
  interface: socketcan
  channel: can0
  bitrate: 1000000
mocap:
  server_address: 192.168.1.10
  local_address: 192.168.1.20
  multicast: false
  multicast_group: 239.255.42.99
  command_port: 1510
  data_port: 1511
# Foxglove live view (tdcr up starts it; --no-live-view turns it off). Open ws://HOST:PORT in Foxglove.
# Keep host on loopback unless the lab network is trusted: the server has no authentication.
live_view:
  enabled: true
  host: 127.0.0.1
  port: 8765

# Motor command watchdog (tdcr.can.watchdog): during a trial, no /tdcr/motor/command for `timeout` s
# (the trial runner died) ramps every tendon to `release_tension` N over `ramp_time` s.
# the runner commands at 120 Hz: 30 missed frames
command_watchdog:
  timeout: 0.25
  release_tension: 0.3
  ramp_time: 0.5

# SCHED_FIFO priorities of the sensor path's processes (tdcr.rig.RealtimeSettings, docs/timing.md), taken
# once each is built where the OS allows it: give the lab user an rtprio limit
# (/etc/security/limits.d: `@realtime - rtprio 98`) or CAP_SYS_NICE; else they run at normal priority
# and their logs say so. The motor driver's SYNC cycle threads take 50/49/48 themselves.
realtime:
  loadcell: 55
  motor_driver: 45
  mocap: 45
  estimator: 50
