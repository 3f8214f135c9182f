"""The core stays ROS-free: only tdcr.nodes imports rclpy or ROS message packages.

The CLI is the front door that starts nodes, so it may import tdcr.nodes (lazily, inside its
handlers), but never rclpy or messages itself; the core imports neither.
"""

import ast
from pathlib import Path

import tdcr

ROS_MODULES = {"rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "diagnostic_msgs", "visualization_msgs",
               "std_srvs", "builtin_interfaces", "rosidl_runtime_py", "launch", "launch_ros"}


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield node.lineno, [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, [node.module]


def test_only_nodes_import_ros():
    root = Path(tdcr.__file__).parent
    offenders = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if rel.parts[0] == "nodes":
            continue
        for lineno, names in _imports(path):
            for name in names:
                ros = name.split(".")[0] in ROS_MODULES
                reaches_nodes = name.startswith("tdcr.nodes") and rel.parts[0] != "cli"
                if ros or reaches_nodes:
                    offenders.append(f"{rel}:{lineno} imports {name}")
    assert not offenders, f"ROS imported outside tdcr/nodes: {offenders}"


def test_layering_check_catches_a_violation(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from rclpy.node import Node\n")
    assert any("rclpy" in n for _, names in _imports(bad) for n in names)
