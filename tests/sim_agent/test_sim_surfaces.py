"""Surfaces as data: the built-in table, seeded texture, user surfaces from TOML/JSON."""

import json

import numpy as np
import pytest

from sim_agent import model
from sim_agent.surfaces import BUILTIN, SurfaceError, get_surface, load_surfaces


def test_builtin_family():
    assert set(BUILTIN) == {"A", "B", "C", "D"}
    assert BUILTIN["B"].solref_timeconst > BUILTIN["A"].solref_timeconst
    assert BUILTIN["A"].knots().shape == (0, 5) and len(BUILTIN["C"].knots()) > 100
    np.testing.assert_array_equal(BUILTIN["D"].knots(), BUILTIN["D"].knots())  # seeded
    fr = BUILTIN["D"].knots()[:, 4]
    assert fr.min() < fr.max()  # varying friction
    for s in BUILTIN.values():
        assert all(isinstance(v, (str, float, bool)) for v in s.parameters().values())


def test_user_surfaces_from_toml_and_json(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('[surfaces.E]\nbase = "B"\ndescription = "mud"\nsolref_timeconst = 0.08\nfriction = 0.7\n')
    table = load_surfaces(toml)
    e = get_surface("E", table)
    assert e.solref_timeconst == 0.08 and e.friction == 0.7 and e.solimp_d0 == BUILTIN["B"].solimp_d0
    sim = model.build(e)
    assert sim.model.geom_solref[sim.floor_geom][0] == pytest.approx(0.08)
    js = tmp_path / "s.json"
    js.write_text(json.dumps({"surfaces": {"F": {"base": "C", "texture_seed": 9}}}))
    assert not np.array_equal(load_surfaces(js)["F"].knots(), BUILTIN["C"].knots())


@pytest.mark.parametrize("text, what", [
    ('[surfaces.E]\nhardnes = "soft"\n', "hardnes"),
    ('[surfaces.E]\nfriction = "high"\n', "friction"),
    ('[surfaces.E]\nsolref_timeconst = 0.001\n', "solref_timeconst"),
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
