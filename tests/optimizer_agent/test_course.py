"""The course decisions (optimizer_agent.course) on synthetic descriptors with known answers: a
clearly different floor switches in one window, noise within the hysteresis never flaps, an
unknown floor tries the nearest surfaces' picks and keeps the best measured, and the switch delay
is the distance from a boundary to the switch after it."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common import messages as m
from common.course import parse_course
from optimizer_agent.archive import ArchiveError, Entry
from optimizer_agent.course import UNKNOWN, Chooser, Pick, choose, switch_delay_m


def desc(sinkage: float, tilt: float = 1.0) -> m.TerrainDescriptor:
    return m.TerrainDescriptor(sinkage_mm=sinkage, bounce_mm=1.0, speed_ratio=1.0, tilt_deg=tilt,
                               acc_bands=[1.0, 1.0, 1.0], gyro_bands=[0.1, 0.1, 0.1])


# sinkage scale is 5 mm a unit: A and B lie 3 units apart, C 6
SINKAGE = {"A": 0.0, "B": 15.0, "C": 30.0}
TABLE = {s: Pick(s, f"{s}:run/e{i}", {"i": i}, 10.0 + i, -0.1, desc(v), desc(v)) for i, (s, v) in
         enumerate(SINKAGE.items())}


def test_a_clearly_different_floor_switches_in_one_window():
    c = Chooser(TABLE, "A")
    assert c.step(desc(0.2), 10, -0.1).walk == "A:run/e0"
    d = c.step(desc(14.5), 10, -0.1)
    assert (d.sensed, d.believed, d.walk, d.why) == ("B", "B", "B:run/e1", "switch")


@given(st.lists(st.floats(-2.0, 2.0), min_size=1, max_size=30))
def test_noise_within_the_hysteresis_never_flaps(noise):
    c = Chooser(TABLE, "A", unknown_distance=10.0)
    # at most 2 mm from A (0.4 units), B 3 units away: a window is compared with the anchor (what
    # the walker measured here, as noisy), so two noises add up, 0.8 units at most: A stays nearest
    for x in noise:
        assert c.step(desc(x), 10, -0.1).walk == "A:run/e0"


def test_a_walker_s_own_bias_cancels_against_its_anchor():
    """The walker measures every floor 6 mm deeper than its archived evaluation: B's sinkage on A
    would be nearer B's expectation without the anchor; with it (what it measured on A) A stays."""
    c = Chooser(TABLE, "A", unknown_distance=10.0, margin=0.9)
    for _ in range(3):
        assert c.step(desc(6.0), 10, -0.1, steady=True).believed == "A"  # nearest A: confirms, anchors
    for _ in range(3):
        assert c.step(desc(8.5), 10, -0.1).believed == "A"  # nearer B (15) than A (0) by the archive alone
    assert c.step(desc(6.0 + 15.0), 10, -0.1).sensed == "B"  # a real change of 15 mm: B


def test_the_first_walker_holds_its_floor_until_anchored_on_steady_windows():
    """The first window starts from standing (as an archived evaluation does); steady walking then
    measures 9 mm deeper: 1.2 units from B's expectation, 1.8 from A's, but short of where B is
    (3 units from A, the archive's own spacing): A is held until the walker is anchored on it,
    and then a change of 15 mm from there is B."""
    c = Chooser(TABLE, "A", unknown_distance=10.0)
    assert c.step(desc(0.0), 10, -0.1).believed == "A"
    for _ in range(3):
        assert c.step(desc(9.0), 10, -0.1).believed == "A"
    d = c.step(desc(9.0 + 15.0), 10, -0.1)
    assert (d.sensed, d.believed, d.walk) == ("B", "B", "B:run/e1")


def test_an_unknown_floor_tries_the_nearest_picks_and_keeps_the_best_measured():
    c = Chooser(TABLE, "A", unknown_distance=1.0, tries=2)
    far = desc(7.5, tilt=6.0)  # between A and B, far from both
    d1 = c.step(far, 8.0, -0.1)  # A's pick walked it at 8 m/min; B's next
    assert (d1.sensed, d1.believed, d1.walk) == (UNKNOWN, UNKNOWN, "B:run/e1")
    d2 = c.step(far, 12.0, -0.1)  # B's pick: 12 m/min, the best
    assert d2.walk == "B:run/e1" and d2.why == "unknown floor: the best measured"
    assert c.step(far, 11.0, -0.1).walk == "B:run/e1"
    once = c.step(desc(0.1), 10.0, -0.1)  # a known floor for one window: not left yet
    assert (once.sensed, once.believed, once.walk) == ("A", UNKNOWN, "B:run/e1")
    back = c.step(desc(0.1), 10.0, -0.1)  # and for a second: left
    assert (back.sensed, back.believed, back.walk) == ("A", "A", "A:run/e0")


def test_min_stability_bounds_what_is_kept_and_what_is_picked():
    c = Chooser(TABLE, "A", min_stability=-0.2, unknown_distance=1.0, tries=2)
    far = desc(7.5, tilt=6.0)
    c.step(far, 8.0, -0.1)
    assert c.step(far, 12.0, -0.5).walk == "A:run/e0"  # B's faster walk was too unstable

    class E:
        def __init__(self, speed, stability):
            self.speed_m_per_min, self.stability = speed, stability

    front = [E(12, -0.3), E(9, -0.15), E(5, -0.05)]
    assert choose(front, "speed", None) is front[0]
    assert choose(front, "speed", -0.2) is front[1]
    assert choose(front, "speed", -0.01) is front[2]  # none is stable enough: the most stable
    assert choose(front, "stability", None) is front[2]


def test_the_switch_delay_counts_the_boundaries_that_needed_one():
    segs = parse_course("A:3,B:3,C:2,A:2", {"A", "B", "C"})
    wanted = ["a", "b", "c", "a"]
    assert switch_delay_m(segs, wanted, "a", [(3.4, "b"), (6.2, "c"), (8.6, "a")]) == pytest.approx(np.mean([0.4, 0.2, 0.6]))
    # never switched onto C's segment: its whole length; A's pick then walks the last (no switch needed)
    assert switch_delay_m(segs, wanted, "a", [(3.4, "b"), (8.5, "a")]) == pytest.approx(np.mean([0.4, 2.0, 0.5]))
    assert switch_delay_m(segs, ["a", "a", "a", "a"], "a", []) == 0.0


def test_what_is_measured_on_a_known_floor_is_kept():
    c = Chooser(TABLE, "A")
    c.step(desc(0.0), 11.0, -0.1)  # A's pick on A
    d = c.step(desc(15.0), 11.5, -0.1)  # A's pick on B, steady: 11.5 m/min there; B's pick is tried
    assert d.walk == "B:run/e1"
    assert c.step(desc(15.0), 9.0, -0.1, steady=False).walk == "B:run/e1"  # its legs still changing: no verdict
    d = c.step(desc(15.0), 10.0, -0.1)  # B's pick measured slower on B than A's: back to A's
    assert (d.believed, d.walk, d.why) == ("B", "A:run/e0", "the best measured here")
    assert c.step(desc(15.0), 11.4, -0.1).walk == "A:run/e0"


def _entry(speed, stability, cot):
    return Entry("r", f"e{speed}", "A", "sim", "ok", speed, stability, {}, None, None, cot)


def test_prefer_cot_picks_the_lowest_cost_of_transport_among_those_that_have_one():
    front = [_entry(12, -0.3, 2.5), _entry(9, -0.15, None), _entry(5, -0.05, 1.9), _entry(4, -0.04, 1.9)]
    assert choose(front, "cot", None, "A") is front[2]  # the lowest; of two equal, the faster
    with pytest.raises(ArchiveError, match="surface A: no member of its front has a cost of transport"):
        choose([_entry(12, -0.3, None), _entry(9, -0.1, None)], "cot", None, "A")
    plain = [Entry("r", "e1", "A", "sim", "ok", 12, -0.3, {}, None)]  # an archive from before the energy
    with pytest.raises(ArchiveError, match="use --prefer speed or stability"):
        choose(plain, "cot", None, "A")


def test_a_floor_that_fits_the_belief_much_worse_switches_in_one_steady_window():
    """Once A has confirmed itself (its distance small), a steady window nearer B, though by less
    than the margin and only once, switches at once: A fits it far worse than it did. While the
    legs change (not steady) the same window keeps A: a second window or the margin decides."""
    for steady, believed in ((True, "B"), (False, "A")):
        c = Chooser(TABLE, "A", unknown_distance=10.0)
        for x in (0.5, -0.5, 0.5, 0.0):
            assert c.step(desc(x), 10, -0.1).believed == "A"
        d = c.step(desc(8.0), 10, -0.1, steady=steady)  # A 1.6 units away, B 1.4: within the margin
        assert (d.sensed, d.believed) == ("B", believed)


def test_a_belief_that_fits_far_worse_gives_way_to_a_surface_nearly_as_near():
    """A window 2.4 mm deep: A stays nearest, but it is 4 times as far from A as A's confirming
    windows were. With B 1 unit from A (within the margin of the window) the floor is not A any
    more: B is believed. With B 3 units away (TABLE) nothing else is nearly as near: A stays."""
    near = dict(TABLE, B=Pick("B", "B:run/e1", {"i": 1}, 11.0, -0.1, desc(5.0), desc(5.0)))
    for table, believed in ((near, "B"), (TABLE, "A")):
        c = Chooser(table, "A", unknown_distance=10.0)
        for y in (0.5, -0.5, 0.5, 0.0):
            assert c.step(desc(y), 10, -0.1).believed == "A"
        d = c.step(desc(2.4), 10, -0.1)
        assert (d.sensed, d.believed) == ("A", believed)


def test_while_the_legs_change_the_evidence_of_several_windows_decides():
    """With the legs changing, B a little nearer than A (less than the margin) in one window keeps A,
    and so does a second window nearer A again (the evidence of noise cancels); B a little nearer
    in windows enough for their leads to add up to the margin is believed."""
    c = Chooser(TABLE, "A", unknown_distance=10.0)
    assert c.step(desc(0.0), 10, -0.1).believed == "A"
    assert c.step(desc(8.0), 10, -0.1, steady=False).believed == "A"  # B leads by 1.4 against 1.6: 0.125
    assert c.step(desc(2.0), 10, -0.1, steady=False).believed == "A"  # A nearer: B's evidence falls to 0
    assert c.step(desc(8.0), 10, -0.1, steady=False).believed == "A"  # 0.125
    assert c.step(desc(8.0), 10, -0.1, steady=False).believed == "A"  # 0.25
    assert c.step(desc(8.0), 10, -0.1, steady=False).believed == "B"  # 0.375 >= 0.3


def test_an_individual_less_stable_than_the_apriori_one_is_not_kept():
    """A's pick (the a-priori individual) walks A and the first window of B at -0.1; B's pick,
    tried on B, walks faster at -0.2, its legs still changing (what the walk gets counts): A's
    pick walks on. Back on B later, B's pick is not tried again (it measured less stable there).
    With keep_stability off, speed alone decides: B's pick walks until a steady window says."""
    for keep, on_b in ((True, "A:run/e0"), (False, "B:run/e1")):
        c = Chooser(TABLE, "A", unknown_distance=10.0, keep_stability=keep)
        assert c.step(desc(0.0), 10, -0.1).walk == "A:run/e0"
        assert c.step(desc(15.0), 11, -0.1).walk == "B:run/e1"  # B: its pick is tried
        d = c.step(desc(15.0), 12, -0.2, steady=False)
        assert (d.believed, d.walk) == ("B", on_b)
    assert c.reference_stability("B") == pytest.approx(-0.1) and c.expected_stability("B:run/e1", "B") == pytest.approx(-0.2)
    c = Chooser(TABLE, "A", unknown_distance=10.0, keep_stability=True)
    for x, speed, stability in ((0.0, 10, -0.1), (15.0, 11, -0.1), (15.0, 12, -0.2), (15.0, 11, -0.1)):
        c.step(desc(x), speed, stability)
    assert c.step(desc(0.0), 10, -0.1).walk == "A:run/e0"  # A again
    assert c.step(desc(15.0), 11, -0.1).walk == "A:run/e0"  # B again: not B's pick


def test_a_faster_individual_as_stable_is_kept_and_the_reference_stands_in_where_the_apriori_one_never_walked():
    """B's pick measures faster and more stable on B than A's pick: kept. On C only B's pick walked
    (it came in walking): the reference there is A's pick's mean elsewhere (-0.1), so C's pick,
    faster at -0.15, is not kept, and B's pick (-0.09) is."""
    c = Chooser(TABLE, "A", unknown_distance=10.0, keep_stability=True)
    c.step(desc(0.0), 10, -0.1)
    assert c.step(desc(15.0), 11, -0.1).walk == "B:run/e1"
    assert c.step(desc(15.0), 12, -0.05).walk == "B:run/e1"
    assert c.step(desc(30.0), 11.5, -0.09).walk == "C:run/e2"  # C: its pick is tried
    assert c.reference_stability("C") == pytest.approx(-0.1)
    d = c.step(desc(30.0), 13, -0.15)
    assert (d.believed, d.walk) == ("C", "B:run/e1")


def test_on_an_unknown_floor_an_individual_expected_less_stable_is_not_tried():
    """B's pick measured 0.1 less stable than A's pick on B: on an unknown floor it is expected
    0.1 less stable there too, and of the nearest picks only A's (walking) and C's are tried."""
    c = Chooser(TABLE, "A", unknown_distance=1.0, tries=3, keep_stability=True)
    for x, speed, stability in ((0.0, 10, -0.1), (15.0, 11, -0.1), (15.0, 12, -0.2)):
        c.step(desc(x), speed, stability)
    assert c.walking == "A:run/e0"
    far = desc(7.5, tilt=6.0)
    walked = [c.step(far, speed, -0.1).walk for speed in (8.0, 9.0, 8.5, 9.0)]
    assert walked == ["C:run/e2", "C:run/e2", "C:run/e2", "C:run/e2"]
    assert c.expected_stability("B:run/e1", "unknown#1") == pytest.approx(-0.2)
