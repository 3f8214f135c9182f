# The emulated rig with the ideal twin profile (nominal robot, elastic, ideal sensors): `--rig sim-ideal`.
emulated: true
twin:
  profile: ideal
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
