import numpy as np
import pytest

from tdcr.errors import ConfigError
from tdcr.trials import TrialSpec, direction_weights, load_campaign, staircase, tension_schedule


def test_paper_campaign_matches_paper_counts():
    c = load_campaign("paper")
    no_pl = [t for t in c.trials if t.payload_g == 0]
    pl = [t for t in c.trials if t.payload_g > 0]
    assert (len(no_pl), len(pl)) == (24, 26)
    assert sum(t.samples for t in no_pl) == 3465 and sum(t.samples for t in pl) == 6052
    assert {t.payload_g for t in pl} == {5, 10, 20, 50}
    assert {t.shape for t in c.trials} == {"C", "S"}


def test_staircase_pulls_then_releases():
    spec = TrialSpec(id="x", shape="C", samples=200, steps=4)
    m = staircase(spec)
    assert m.max() == pytest.approx(1.0) and m[-1] == pytest.approx(0.0)
    top = int(np.argmax(m))
    assert np.all(np.diff(m[:top + 1]) >= -1e-12) and np.all(np.diff(m[top:]) <= 1e-12)


def test_c_and_s_pull_opposite_distal_sides(robot):
    c = tension_schedule(robot, TrialSpec(id="c", shape="C", direction_deg=0.0, samples=100))
    s = tension_schedule(robot, TrialSpec(id="s", shape="S", direction_deg=0.0, samples=100))
    names = robot.tendon_names
    # Proximal: p1 (0 deg) pulls towards 0 deg in both. Distal: C pulls d1/d3 (+-60 deg), S pulls d2 (180 deg).
    assert c[:, names.index("p1")].max() > 2.0 and s[:, names.index("p1")].max() > 2.0
    assert c[:, names.index("d2")].max() == pytest.approx(0.3)
    assert s[:, names.index("d2")].max() > 2.0
    assert (c <= robot.limits.tension_max).all() and (c >= 0).all()
    w = direction_weights(robot, 0, 0.0)
    assert w[names.index("p1")] == 1.0 and w[names.index("d1")] == 0.0


def test_bad_campaign_names_key(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("name: x\ntrials:\n  - {id: a, shape: Q}\n")
    with pytest.raises(ConfigError, match=r"trials\.0\.shape"):
        load_campaign(f)
