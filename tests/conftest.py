import pytest

import monoavoid  # noqa: F401 - configures the GL backend
from monoavoid.sim.env import StreetCourseEnv

CLEAR_CARS = [3.5, -3.5, 3.5, -3.5, 3.5, -3.5]  # cars pushed to the sides: the centre line is free


@pytest.fixture(scope="module")
def env():
    environment = StreetCourseEnv()
    yield environment
    environment.close()
