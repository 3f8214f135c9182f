# The stack on a full ROS 2 Jazzy install (system rclpy, not the PyPI wheels), for the real rig.
# Build from the repository root:   docker build -f docker/Dockerfile -t tdcr .
# (Not built in this project's CI: there is no Docker engine there.)
FROM ros:jazzy

ENV DEBIAN_FRONTEND=noninteractive PIP_BREAK_SYSTEM_PACKAGES=1
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-numpy python3-scipy python3-yaml python3-can python3-matplotlib \
        python3-pydantic python3-tqdm python3-rich can-utils iproute2 \
        ros-jazzy-diagnostic-msgs ros-jazzy-visualization-msgs ros-jazzy-std-srvs \
    && rm -rf /var/lib/apt/lists/*

# Python libraries rosdep does not have. torch: CPU wheel index; for CUDA use the cu12x index instead.
RUN pip3 install --no-cache-dir canopen cantools rosbags mcap mcap-ros2-support numba \
    && pip3 install --no-cache-dir torch --index-url https://download.pytorch.org/whl/cpu

WORKDIR /ws/src/tdcr
COPY . .
# Build against the system ROS: colcon's ament_python build, without pip pulling the PyPI rclpy.
RUN . /opt/ros/jazzy/setup.sh && cd /ws && colcon build --packages-select tdcr \
    && echo "source /ws/install/setup.bash" >> /root/.bashrc

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "launch", "tdcr", "real.launch.py"]
