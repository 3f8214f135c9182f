# The emulated rig of config/rigs/sim.yaml with its sensor path under SCHED_FIFO (`--rig sim-realtime`):
# what bench/stall_probe.py measures by default (docs/can.md, "Scheduling").
emulated: true
# The twin profile (config/rigs/twin/<profile>.yaml): `realistic` is an as-built printed robot with
# creep, stick-slip friction and sensor errors; `ideal` is the nominal robot (config/rigs/sim-ideal.yaml).
# `seed` overrides the profile's as-built seed (another robot off the same printer).
twin:
  profile: realistic
can:
  interface: virtual
  channel: tdcr_sim
  bitrate: 1000000
mocap:
  server_address: 127.0.0.1
  local_address: 127.0.0.1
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
# the trial runner is another process on this loaded host: a 1 s pause is not a dead runner
command_watchdog:
  timeout: 1.0
  release_tension: 0.3
  ramp_time: 0.5

# SCHED_FIFO priorities of the sensor path's processes (tdcr.rig.RealtimeSettings, docs/can.md "Scheduling"),
# taken once each is built and only where the OS allows it (else normal priority, said in its log): the
# emulated devices first, as hardware keeps its own time; then the estimator. 0 or absent: normal.
# The trial runner stays at normal priority and can starve behind them on 2 cores (see sim.yaml).
realtime:
  sim_rig: 60
  mocap: 45
  estimator: 50
