"""A small generated world shared by the GAIL tests (pipeline.gail.toyworld)."""

import numpy as np
import pytest
import torch

from pipeline.gail.expert import expert_from_enriched
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route
from pipeline.gail.weather_torch import TorchWeather


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def cube():
    return toy_cube()


@pytest.fixture(scope="session")
def flights_df(cube):
    return toy_flights(cube, 12, np.random.default_rng(7))


@pytest.fixture(scope="session")
def expert(flights_df):
    return expert_from_enriched(flights_df)


@pytest.fixture(scope="session")
def weather(cube):
    return TorchWeather(cube, dtype=torch.float64)


@pytest.fixture(scope="session")
def route():
    return toy_route()
