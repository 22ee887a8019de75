"""Explore progress: a robot dithering in place and seeing nothing new gives up what it pursued."""

from __future__ import annotations

import pytest

from planning.progress import ExploreProgress, ProgressParams


def test_to_and_fro_seeing_nothing_new_gives_up_the_pursued_attractors_once() -> None:
    watch = ExploreProgress(ProgressParams(looks=8, radius=0.5, min_new=10))
    north, south = (1.8, 4.0), (1.8, 2.0)
    out = []
    for k in range(8):  # 0.28 m to and fro, as in the office (focus seed 3, cycles 97-118)
        out.append(watch.add(1.8, 3.0 + 0.28 * (k % 2), 1, north if k % 2 == 0 else south))
    assert all(len(o) == 0 for o in out[:-1])
    assert sorted(map(tuple, out[-1].tolist())) == [south, north] and watch.stalls == 1  # each once
    # the watch starts afresh: the next LOOK alone gives nothing up
    assert len(watch.add(1.8, 3.0, 0, north)) == 0


def test_a_transit_over_explored_floor_or_a_look_that_sees_new_floor_is_progress() -> None:
    transit = ExploreProgress()
    assert all(len(transit.add(0.27 * k, 0.0, 0, (5.0, 0.0))) == 0 for k in range(20))
    seeing = ExploreProgress()
    assert all(len(seeing.add(0.0, 0.05 * (k % 2), 3, (5.0, 0.0))) == 0 for k in range(20))
    assert transit.stalls == seeing.stalls == 0


def test_bad_progress_params_are_refused() -> None:
    with pytest.raises(ValueError, match="progress"):
        ProgressParams(looks=1)
    # LOOKs that pursued nothing give nothing up, stalled or not
    idle = ExploreProgress(ProgressParams(looks=2))
    assert idle.add(0.0, 0.0, 0, None).shape == (0, 2) and idle.add(0.0, 0.0, 0, None).shape == (0, 2)
    assert idle.stalls == 1
