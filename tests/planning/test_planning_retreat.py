"""The retreat of a boxed-in robot: back along the path its body drove, never across unknown floor."""

from __future__ import annotations

import numpy as np

from planning.retreat import distance_to_path, retreat_index


def test_distance_to_a_polyline_is_to_its_nearest_segment() -> None:
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    d = distance_to_path(np.array([[0.5, 0.2], [1.3, 0.5], [2.0, 2.0], [0.0, 0.0]]), path)
    assert np.allclose(d, [0.2, 0.3, np.hypot(1.0, 1.0), 0.0])
    assert np.allclose(distance_to_path(np.array([[3.0, 4.0]]), path[:1]), [5.0])


def test_a_robot_that_drove_straight_into_a_dead_end_backs_out_its_way_in() -> None:
    # the office's seed 7: 0.1-0.27 m steps east to the wall, then still (repeated LOOK poses)
    trail = np.array([[3.93, 3.42], [4.19, 3.52], [4.46, 3.61], [4.57, 3.46], [4.66, 3.37], [4.68, 3.44], [4.68, 3.44]])
    assert retreat_index(trail) == 1  # (4.19, 3.52)  # the first LOOK 0.5 m back
    # the nearer one when it is asked for less
    assert retreat_index(trail, back=0.2) == 2  # (4.46, 3.61)


def test_the_chord_never_cuts_a_corner_of_the_driven_path() -> None:
    # round a box corner: north 0.6 m, then east 0.6 m; the chord back to the start crosses the box
    trail = np.array([[0.0, 0.0], [0.0, 0.3], [0.0, 0.6], [0.3, 0.6], [0.6, 0.6]])
    assert retreat_index(trail, back=1.0) == 2  # (0.0, 0.6)  # back to the corner, not across it
    here = np.array([0.6, 0.6])
    chord = here + np.linspace(0, 1, 20)[:, None] * (np.array([0.0, 0.6]) - here)
    assert distance_to_path(chord, trail).max() < 1e-9


def test_no_path_to_back_along_is_no_retreat() -> None:
    assert retreat_index(np.array([[1.0, 1.0]])) is None
    assert retreat_index(np.array([[1.0, 1.0], [1.0, 1.0], [1.05, 1.0]])) is None  # 5 cm: not worth a move
    # it turned sharply at once: no earlier pose has a chord on the path
    assert retreat_index(np.array([[0.0, 0.0], [0.0, 0.5], [0.5, 0.5]]), tolerance=0.1) == 1
    assert retreat_index(np.array([[0.0, 0.0], [0.0, 0.1], [0.05, 0.1]]), tolerance=0.01) is None
