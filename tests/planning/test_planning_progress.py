"""Explore progress: a robot dithering in place and seeing nothing new gives up what it pursued."""

from __future__ import annotations

import pytest

from planning.progress import ExploreProgress, ProgressParams


def test_dithering_in_place_seeing_nothing_new_gives_up_the_pursued_attractors_once() -> None:
    watch = ExploreProgress(ProgressParams(looks=8, radius=0.5, min_new=10))
    north, south = (1.8, 4.0), (1.8, 2.0)
    out = []
    for k in range(8):  # within 0.3 m, never twice at the same pose
        out.append(watch.add(1.8 + 0.04 * k, 3.0 + 0.28 * (k % 2), 1, north if k % 2 == 0 else south))
    assert all(len(o) == 0 for o in out[:-1])
    assert sorted(map(tuple, out[-1].tolist())) == [south, north] and watch.stalls == 1  # each once
    # the watch starts afresh: the next LOOK alone gives nothing up
    assert len(watch.add(1.8, 3.0, 0, north)) == 0


def test_to_and_fro_between_two_poses_is_given_up_at_the_fifth_look() -> None:
    """Office, B12 by the east wall: 14 cycles between two poses 0.26 m apart, pursuing one point."""
    watch = ExploreProgress(ProgressParams(looks=8, radius=0.5, min_new=10))
    a, b, point = (4.443, -0.366), (4.699, -0.293), (4.887, -0.479)
    poses = [a, b, (a[0], a[1] - 0.018), (b[0], b[1] - 0.018), (a[0], a[1] - 0.018)]
    out = [watch.add(x, y, 1, point) for x, y in poses]
    assert all(len(o) == 0 for o in out[:-1]) and out[-1].tolist() == [list(point)] and watch.stalls == 1
    # a to-and-fro that sees new floor each time is progress; so is one drifting along
    seeing = ExploreProgress()
    assert all(len(seeing.add(*(a if k % 2 else b), 3, point)) == 0 for k in range(7))
    drifting = ExploreProgress()
    assert all(len(drifting.add(0.1 * k, 0.25 * (k % 2), 0, point)) == 0 for k in range(7))


def test_a_transit_over_explored_floor_or_a_look_that_sees_new_floor_is_progress() -> None:
    transit = ExploreProgress()
    assert all(len(transit.add(0.27 * k, 0.0, 0, (5.0, 0.0))) == 0 for k in range(20))
    seeing = ExploreProgress()
    assert all(len(seeing.add(0.0, 0.05 * (k % 2), 3, (5.0, 0.0))) == 0 for k in range(20))
    assert transit.stalls == seeing.stalls == 0


def test_bad_progress_params_are_refused() -> None:
    with pytest.raises(ValueError, match="progress"):
        ProgressParams(looks=1)
    with pytest.raises(ValueError, match="repeats"):
        ProgressParams(looks=4, repeats=5)
    # LOOKs that pursued nothing give nothing up, stalled or not
    idle = ExploreProgress(ProgressParams(looks=3, repeats=3))
    assert all(idle.add(0.0, 0.0, 0, None).shape == (0, 2) for _ in range(3))
    assert idle.stalls == 1
