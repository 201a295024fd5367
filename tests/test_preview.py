"""The scenario preview puts its scale bar, legend and camera inset where they hide least of the road."""

import numpy as np

from lkbench.preview import PLACES, _emptiest_places


def test_each_overlay_goes_to_a_free_place_off_the_road():
    # A road along the bottom edge and up the left edge (axes fractions): the lower and left places are taken.
    along = np.linspace(0, 1, 200)
    road = np.concatenate([np.column_stack([along, np.full(200, 0.05)]), np.column_stack([np.full(200, 0.05), along])])
    inset, legend, bar = _emptiest_places(road, [(0.36, 0.40), (0.3, 0.2), (0.25, 0.11)])
    assert inset == "upper right"  # the largest first, to the first empty place
    assert {legend, bar} == {"center right", "upper center"}  # the other empty places, never the road's


def test_with_no_road_every_overlay_takes_the_first_free_place_in_order():
    places = _emptiest_places(np.empty((0, 2)), [(0.1, 0.1)] * 3)
    assert places == list(PLACES)[:3]
