import numpy as np
import pytest

from selftrig_ros.core.errors import ConfigError, InvalidInputError
from selftrig_ros.core.dynamics.model import advance_pose
from selftrig_ros.core.dynamics.reference import ReferenceSchedule, ReferenceTrajectory


def test_case_study_schedule_matches_the_paper():
    schedule = ReferenceSchedule.case_study()
    np.testing.assert_allclose(schedule.nominal([0.0, 1.82, 1.83, 8.79, 8.8, 12.0]),
                               [[1, 1], [1, 1], [0.6, 0.15], [0.6, 0.15], [2, 2], [2, 2]])


def test_pose_is_continuous_and_follows_the_true_input_between_knots():
    traj = ReferenceTrajectory(schedule=ReferenceSchedule.case_study(), horizon=12.0,
                               rng=np.random.default_rng(0))
    eps = 1e-9
    before = traj.pose(traj.knots[1:] - eps)
    after = traj.pose(traj.knots[1:])
    np.testing.assert_allclose(before, after, atol=1e-7)
    t0, dt = 3.1, 0.05
    expected = advance_pose(traj.pose(t0), traj.velocity(t0), np.array([dt]))
    np.testing.assert_allclose(traj.pose(t0 + dt), expected, atol=1e-12)


def test_disturbance_stays_in_its_box_and_is_seeded():
    a = ReferenceTrajectory(schedule=ReferenceSchedule.case_study(), horizon=12.0, rng=np.random.default_rng(5))
    b = ReferenceTrajectory(schedule=ReferenceSchedule.case_study(), horizon=12.0, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a.velocities, b.velocities)
    deviation = a.velocities - ReferenceSchedule.case_study().nominal(a.knots)
    assert np.abs(deviation).max() <= 0.15


@pytest.mark.parametrize("starts, velocities", [((0.5,), ((1, 1),)), ((0.0, 2.0, 1.0), ((1, 1), (1, 1), (1, 1))),
                                                ((0.0,), ((np.nan, 1.0),))])
def test_bad_schedules_are_rejected(starts, velocities):
    with pytest.raises(ConfigError):
        ReferenceSchedule(starts=starts, velocities=velocities)


def test_negative_time_is_rejected():
    traj = ReferenceTrajectory(schedule=ReferenceSchedule.constant(1.0, 1.0), horizon=1.0, rng=np.random.default_rng(0))
    with pytest.raises(InvalidInputError, match="-1"):
        traj.pose(-1.0)
