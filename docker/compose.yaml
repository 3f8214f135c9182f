# The real rig: host network (DDS and Motive's NatNet UDP), the can0 SocketCAN interface of the host.
#   ROS_DOMAIN_ID=7 docker compose -f docker/compose.yaml up
# Bring can0 up on the host first: sudo ip link set can0 up type can bitrate 1000000
services:
  tdcr:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: tdcr:latest
    network_mode: host          # SocketCAN interfaces and NatNet multicast/unicast live in the host netns
    ipc: host                   # Fast DDS shared-memory transport between containers and host
    cap_add: [NET_ADMIN]
    environment:
      - ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}
      - ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-SUBNET}
    volumes:
      - ../bags:/ws/src/tdcr/bags
      - ../models:/ws/src/tdcr/models
      - ../config:/ws/src/tdcr/config
    command: ["ros2", "launch", "tdcr", "real.launch.py", "rig:=/ws/src/tdcr/config/rigs/real.yaml"]
