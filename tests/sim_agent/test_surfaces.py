"""Surfaces as data: the built-in table, seeded texture, user surfaces from TOML/JSON."""

import json
from dataclasses import replace

import numpy as np
import pytest

from sim_agent import model
from sim_agent.surfaces import BUILTIN, SurfaceError, get_surface, load_surfaces


def test_builtin_family():
    assert set(BUILTIN) == {"A", "B", "C", "D"}
    assert BUILTIN["B"].contact_stiffness < BUILTIN["A"].contact_stiffness / 5  # soft
    assert BUILTIN["A"].knots().shape == (0, 4) and len(BUILTIN["C"].knots()) > 100
    np.testing.assert_array_equal(BUILTIN["D"].knots(3), BUILTIN["D"].knots(3))  # seeded
    assert not np.array_equal(BUILTIN["D"].knots(3), BUILTIN["D"].knots(4))  # by the evaluation's seed
    d = BUILTIN["D"]
    assert d.texture_stiffness > d.contact_stiffness  # the strands are harder than the soft base
    assert d.pair_friction(True)[0] != d.pair_friction(True)[1]  # direction-dependent friction
    z = BUILTIN["C"].heights(1)
    assert z.max() <= BUILTIN["C"].knot_height_max and z.min() == -BUILTIN["C"].texture_depth
    assert 0.2 < np.mean(z > 0) < 0.6  # knots cover part of the ground
    for s in BUILTIN.values():
        assert all(isinstance(v, (str, float, bool)) for v in s.parameters().values())


def _heights_knot_by_knot(s, seed):
    """The height field as the knots lay it one after another (what heights() does at once)."""
    xs, ys = s.grid()
    z = np.full((len(ys), len(xs)), -s.texture_depth)
    for x, y, r, h in s.knots(seed):
        c0, c1 = np.searchsorted(xs, [x - r, x + r])
        r0, r1 = np.searchsorted(ys, [y - r, y + r])
        dx = xs[c0:c1][None, :] - x
        dy = ys[r0:r1][:, None] - y
        cap = h * (1.0 - (dx * dx + dy * dy) / (r * r))
        z[r0:r1, c0:c1] = np.maximum(z[r0:r1, c0:c1], np.where(cap > 0, cap, -s.texture_depth))
    return z


@pytest.mark.parametrize("name,seed", [("C", 0), ("C", 7), ("D", 1), ("D", 12)])
def test_heights_equal_the_knots_laid_one_by_one(name, seed):
    s = BUILTIN[name]
    np.testing.assert_array_equal(s.heights(seed), _heights_knot_by_knot(s, seed))
    # larger knots, and knots past the field's edges
    wide = replace(s, knot_radius_min=0.03, knot_radius_max=0.05, area_x_max=0.1, area_y_max=0.3)
    np.testing.assert_array_equal(wide.heights(seed), _heights_knot_by_knot(wide, seed))


def test_user_surfaces_from_toml_and_json(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('[surfaces.E]\nbase = "B"\ndescription = "mud"\ncontact_stiffness = 300.0\nfriction = 0.7\n')
    table = load_surfaces(toml)
    e = get_surface("E", table)
    assert e.contact_stiffness == 300.0 and e.friction == 0.7 and e.contact_damping == BUILTIN["B"].contact_damping
    sim = model.build(e)
    assert sim.model.pair_solref[0][0] == pytest.approx(-300.0)  # direct format, the feet's pairs
    assert sim.model.pair_friction[0][0] == pytest.approx(0.7)
    js = tmp_path / "s.json"
    js.write_text(json.dumps({"surfaces": {"F": {"base": "C", "texture_seed": 9}}}))
    assert not np.array_equal(load_surfaces(js)["F"].knots(), BUILTIN["C"].knots())


@pytest.mark.parametrize("text, what", [
    ('[surfaces.E]\nhardnes = "soft"\n', "hardnes"),
    ('[surfaces.E]\nfriction = "high"\n', "friction"),
    ('[surfaces.E]\nfriction_timeconst = 0.001\n', "friction_timeconst"),
    ('[surfaces.E]\ncontact_stiffness = -5\n', "contact_stiffness"),
    ('[surfaces.E]\nbase = "Q"\n', "base"),
    ('surfaces = 3\n', "surfaces"),
    ('[surfaces.E\n', "not valid"),
])
def test_bad_surface_config_is_rejected_naming_the_field(tmp_path, text, what):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(SurfaceError, match=what):
        load_surfaces(p)


def test_unknown_surface_lists_the_known_ones():
    with pytest.raises(SurfaceError, match="A, B, C, D"):
        get_surface("Z")
