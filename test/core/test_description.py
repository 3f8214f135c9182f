import copy

import numpy as np
import pytest
import yaml

from tdcr.description import load_robot, parse_robot
from tdcr.errors import ConfigError
from tdcr.paths import config_dir


def _raw():
    return yaml.safe_load((config_dir() / "robot.yaml").read_text())


def test_default_description_loads(robot):
    assert robot.tendon_names == ["p1", "p2", "p3", "d1", "d2", "d3"]
    assert robot.total_length == pytest.approx(0.270)
    assert robot.limits.tension_max == pytest.approx(4.9)
    # Paper Sec. III: the backbone varies between 4 mm and 12 mm inside each subsegment.
    d = robot.diameter_at(np.linspace(0, robot.total_length, 2001))
    assert d.min() == pytest.approx(0.004, abs=1e-4) and d.max() == pytest.approx(0.012)


@pytest.mark.parametrize("mutate, key", [
    (lambda d: d["segments"][0].__setitem__("length", -0.1), "segments.0.length"),
    (lambda d: d["material"].pop("youngs_modulus"), "material.youngs_modulus"),
    (lambda d: d["tendons"]["routing"][3].__setitem__("segment", 5), "tendons.routing.3.segment"),
    (lambda d: d["actuators"].__setitem__("travel_mxa", 1.0), "actuators.travel_mxa"),
    (lambda d: d["limits"].__setitem__("tension_max", "lots"), "limits.tension_max"),
    (lambda d: d["mocap"]["world_to_base"].__setitem__("rotation_xyzw", [1, 1, 0, 0]), "mocap.world_to_base"),
    (lambda d: d["actuators"]["drives"][1].__setitem__("tendon", "d3"), "actuators.drives"),
])
def test_invalid_descriptions_name_the_key(mutate, key):
    data = copy.deepcopy(_raw())
    mutate(data)
    with pytest.raises(ConfigError) as err:
        parse_robot(data, path=config_dir() / "robot.yaml")
    assert key in str(err.value)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_robot(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("segments: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_robot(bad)


def test_world_to_base_transform(robot):
    tf = robot.mocap.world_to_base
    r = tf.matrix()
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    # The base origin sits 0.5 m above the floor origin in Motive's y-up world (config comment).
    assert np.allclose(tf.apply(np.array([0.0, 0.5, 0.0])), 0.0, atol=1e-12)
    assert np.allclose(tf.apply(np.array([0.0, 0.4, 0.0])), [0, 0, 0.1])
