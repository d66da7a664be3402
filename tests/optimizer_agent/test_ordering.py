"""Evaluation order by nearest leg-length change."""

import numpy as np
from hypothesis import given, strategies as st

from common.parameters import PARAMETER_NAMES
from optimizer_agent.ordering import nearest_neighbour_order, order_genomes

FEMUR, TIBIA = PARAMETER_NAMES.index("femur_length"), PARAMETER_NAMES.index("tibia_length")


def test_known_order_chebyshev_and_euclidean():
    pts = [(40, 90), (5, 0), (0, 20), (30, 30)]
    # Chebyshev from (0, 0): (5,0) d5 -> (0,20) d20 -> (30,30) d30 -> (40,90)
    assert nearest_neighbour_order(pts, (0, 0)) == [1, 2, 3, 0]
    # from the far end: (40,90) -> (30,30); then (5,0) and (0,20) are both 30 away: lowest index
    assert nearest_neighbour_order(pts, (50, 100)) == [0, 3, 1, 2]
    # the metrics differ: from (0,0), (12,12) is 12 away (Chebyshev) or 17 (Euclidean), (0,15) 15
    assert nearest_neighbour_order([(12, 12), (0, 15)], (0, 0), "chebyshev") == [0, 1]
    assert nearest_neighbour_order([(12, 12), (0, 15)], (0, 0), "euclidean") == [1, 0]


def test_ties_go_to_the_lowest_index_and_empty_is_empty():
    assert nearest_neighbour_order([(10, 0), (0, 10), (10, 0)], (0, 0)) == [0, 2, 1]
    assert nearest_neighbour_order([], (0, 0)) == []


def test_order_genomes_uses_mm_from_the_current_morphology():
    g = np.full((3, 18), 0.5)
    g[:, FEMUR] = [1.0, 0.0, 0.5]  # 50, 0, 25 mm
    g[:, TIBIA] = [1.0, 0.0, 0.5]  # 100, 0, 50 mm
    assert order_genomes(g, {"femur_length": 50.0, "tibia_length": 100.0}) == [0, 2, 1]
    assert order_genomes(g, (0.0, 0.0)) == [1, 2, 0]


@given(st.lists(st.tuples(st.floats(0, 50), st.floats(0, 100)), max_size=12),
       st.tuples(st.floats(0, 50), st.floats(0, 100)))
def test_greedy_property(points, start):
    order = nearest_neighbour_order(points, start)
    assert sorted(order) == list(range(len(points)))
    here, left = np.array(start), set(range(len(points)))
    for i in order:  # every step goes to a nearest remaining point
        d = {j: np.abs(np.array(points[j]) - here).max() for j in left}
        assert d[i] == min(d.values())
        left.remove(i)
        here = np.array(points[i])
