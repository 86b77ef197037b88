"""The GAIL toy world with behaviour-cloned policies of two clusters and OnePolicy, shared by the forecast tests."""

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.evaluate.starts import RouteTestSet, build_starts
from pipeline.features import METAR_FEATURES
from pipeline.forecast.forecaster import ForecastModels, ForecastStarts, start_seed
from pipeline.gail.bc import behaviour_clone
from pipeline.gail.config import GailConfig
from pipeline.gail.expert import expert_from_enriched
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route
from pipeline.gail.weather_torch import TorchWeather
from pipeline.predict.approach import SCHEDULE_EDGES_M, cluster_speed_schedule

torch.set_num_threads(1)
KEYS = ("TOY-TOYD-c0", "TOY-TOYD-c1")


@pytest.fixture(scope="session")
def toy():
    cube = toy_cube()
    flights = toy_flights(cube, 12, np.random.default_rng(5))
    first = flights.groupby("flight_id").first()
    labels = pd.Series(np.where(first["lat_deg"] > 40.5, KEYS[0], KEYS[1]), index=first.index)
    test_ids = list(labels.groupby(labels).head(2).index)  # two per cluster
    train = flights[~flights["flight_id"].isin(test_ids)]
    cfg = GailConfig.from_preset("ci", bc_epochs=8)
    cluster = {k: behaviour_clone(expert_from_enriched(train, [f for f in labels.index[labels == k]
                                                                if f not in test_ids]), cfg, uses_metar=False,
                                  seed=1)[0] for k in KEYS}
    one, _ = behaviour_clone(expert_from_enriched(train), cfg, uses_metar=True, seed=2)
    route = toy_route()
    medoids = {k: train[train["flight_id"] == labels.index[(labels == k) & ~labels.index.isin(test_ids)][0]][
        ["lon_deg", "lat_deg", "alt_m"]].to_numpy() for k in KEYS}
    schedules = {k: cluster_speed_schedule(train, set(labels.index[labels == k]), route, SCHEDULE_EDGES_M)
                 for k in KEYS}
    info = pd.DataFrame({"flight_id": test_ids, "true_cluster": labels.loc[test_ids].to_numpy(),
                         "predicted_cluster": labels.loc[test_ids].to_numpy()})
    info = info.join(flights.groupby("flight_id")[list(METAR_FEATURES)].first(), on="flight_id")
    test = RouteTestSet(route, flights[flights["flight_id"].isin(test_ids)], info)
    starts = build_starts(test, (0.0, 0.5))
    t = starts.table
    seeds = [start_seed(0, route.name, f, m) for f, m in zip(t["flight_id"], t["M"], strict=True)]
    return {"route": route, "weather": TorchWeather(cube), "starts": ForecastStarts.from_table(t, seeds),
            "models": ForecastModels(cluster=cluster, one=one, medoids=medoids, approach_speeds=schedules),
            "test": test}


