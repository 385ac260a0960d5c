"""The two-person sequences' bookkeeping (depthpose.bench.people) on hand-made runs: matching the
tracked people to the true ones, the hidden stretch, the summary and its table."""

import numpy as np
import pytest

from depthpose.bench import accuracy, people
from depthpose.bench.people import PeopleRun, hidden_stretch, match_people, summarise
from depthpose.bench.suite import PEOPLE_SUITE, SequenceSpec
from depthpose.skeleton import N_JOINTS
from depthpose.tracker.evaluate import TrackRun, joint_errors


def _person(x: float) -> np.ndarray:
    """(20, 3) joints of a person standing at lateral ``x``."""
    joints = np.zeros((N_JOINTS, 3))
    joints[:, 0] = x
    joints[:, 1] = np.linspace(-1.0, 0.7, N_JOINTS)
    joints[:, 2] = 3.0
    return joints


def test_match_people_pairs_the_nearest_overall():
    truth = np.stack([_person(-0.6), _person(0.6)])
    errors, ids = match_people([(7, _person(0.65)), (3, _person(-0.5))], truth)
    assert ids.tolist() == [3, 7]
    np.testing.assert_allclose(errors, [[0.1] * N_JOINTS, [0.05] * N_JOINTS])
    # One tracked, between the two but nearer the second: the second gets it, the first nobody.
    errors, ids = match_people([(4, _person(0.2))], truth)
    assert ids.tolist() == [0, 4] and np.isnan(errors[0]).all() and np.allclose(errors[1], 0.4)
    # The pairs minimise the sum: 0.3 + 0.4 m rather than the nearest pair first, 0.2 + 0.9 m.
    errors, ids = match_people([(1, _person(0.3)), (2, _person(0.9))], np.stack([_person(0.0), _person(0.5)]))
    assert ids.tolist() == [1, 2] and np.allclose(errors, [[0.3], [0.4]])
    # Nobody tracked, or a tracked person without a pose: nobody matched.
    nobody = np.full((N_JOINTS, 3), np.nan)
    for tracked in ([], [(5, nobody)]):
        errors, ids = match_people(tracked, truth)
        assert ids.tolist() == [0, 0] and np.isnan(errors).all()


def test_hidden_stretch_is_the_longest_run_under_half_in_sight():
    visible = np.array([1.0, 0.4, 1.0, 0.6, 0.3, 0.1, np.nan, 0.2, 0.9, 1.0])
    assert hidden_stretch(visible) == (4, 8)  # out of view (NaN) counts as hidden
    assert hidden_stretch(np.ones(5)) is None
    assert hidden_stretch(np.array([1.0, 0.2, 0.2])) == (1, 3)  # hidden to the end: no reappearance


def _run(together_m: np.ndarray, ids: np.ndarray, alone_m: list[float], visible: np.ndarray) -> PeopleRun:
    """A run in one mode whose every joint of person k is ``together_m[t, k]`` off in frame t."""
    n, p = together_m.shape
    spec = SequenceSpec("pair", "02_05", 0.0, n / 30, ("people",), others=tuple(s for s in PEOPLE_SUITE[0].others))
    alone = []
    for a in alone_m:
        est = np.full((n, N_JOINTS, 3), a / np.sqrt(3))  # every joint a off
        alone.append(TrackRun([], joint_errors(est, np.zeros_like(est))))
    errors = np.repeat(together_m[..., None], N_JOINTS, axis=2)
    return PeopleRun(
        spec=spec, visible=visible, errors={"hybrid": errors}, ids={"hybrid": ids}, alone={"hybrid": alone}
    )


def test_summarise_reports_each_person_together_and_alone():
    nan = np.nan
    together = np.array([[0.05, 0.04], [0.05, 0.04], [nan, 0.04], [nan, 0.04], [0.3, 0.04], [0.2, 0.04], [0.08, 0.04]])
    ids = np.array([[2, 1], [2, 1], [0, 1], [0, 1], [2, 1], [2, 3], [2, 3]])
    visible = np.array([[1, 1], [0.9, 1], [0.2, 1], [0.1, 1], [0.6, 1], [0.8, 1], [1, 1]], dtype=float)
    (result,) = summarise([_run(together, ids, [0.05, 0.04], visible)])
    assert result["name"] == "pair" and result["frames"] == 7 and "people" in result["covers"]
    first, second = result["people"]
    assert first["hidden"] == {"from": 2, "to": 4, "reappears": 4} and second["hidden"] is None
    assert first["visible"] == [1.0, 0.9, 0.2, 0.1, 0.6, 0.8, 1.0]
    h = first["modes"]["hybrid"]
    assert h["together"]["mean_mm"] == pytest.approx(136.0) and h["together"]["frames_without_pose"] == 2
    assert h["alone"]["mean_mm"] == pytest.approx(50.0) and h["ratio"] == pytest.approx(2.72)
    assert h["ids"] == [2] and h["frames_to_within_after_hidden"] == 2  # frame 6, 8 cm
    assert h["frame_error_mm"] == [50.0, 50.0, None, None, 300.0, 200.0, 80.0]
    other = second["modes"]["hybrid"]
    assert (
        other["ids"] == [1, 3]
        and other["ratio"] == pytest.approx(1.0)
        and other["frames_to_within_after_hidden"] is None
    )
    md = people.markdown([result])
    assert "## Two people" in md and "| pair | " in md and "| hybrid | 136 | 2 | 50 | 2.72 | 2 | 2-3 | 2 |" in md
    assert people.markdown([]) == ""


def test_the_runners_take_their_own_sequences(database_claiming):
    single = SequenceSpec("single", "02_05", 0.0, 0.1, ("arms",))
    with pytest.raises(ValueError, match="must be sequences of several people, got \\['single'\\]"):
        people.run_suite([single], body=None, database=database_claiming(("02_02",)))
    with pytest.raises(ValueError, match="several people go through depthpose.bench.people.run_suite"):
        accuracy.run_suite([PEOPLE_SUITE[0]], body=None, database=database_claiming(("02_02",)))
    assert people.frames_to_run(PEOPLE_SUITE[:1], ("hybrid",)) == 120 * 3 * 2  # together and each alone
