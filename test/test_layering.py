"""The core stays ROS-free: only tdcr.nodes may import rclpy or ROS message packages."""

import ast
from pathlib import Path

import tdcr

ROS_MODULES = {"rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "diagnostic_msgs", "visualization_msgs",
               "std_srvs", "builtin_interfaces", "rosidl_runtime_py"}


def test_only_nodes_import_ros():
    root = Path(tdcr.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        rel = path.relative_to(root)
        if rel.parts[0] == "nodes":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            if any(n.split(".")[0] in ROS_MODULES or n.startswith("tdcr.nodes") for n in names):
                offenders.append(f"{rel}:{node.lineno}")
    assert not offenders, f"ROS imported outside tdcr/nodes: {offenders}"
