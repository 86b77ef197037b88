"""Clustering on the ingested tiny synthetic world: K = 2 recovering the hidden LEMD configuration."""

import dagster as dg
import pandas as pd
import pytest

from assets import clustering, ingest
from assets.landing import landing_inventory
from assets.partitions import CLUSTERS
from pipeline.cluster.classifier import load_classifier
from pipeline.lake import DataLake
from pipeline.synth import WorldSpec, generate_world
from pipeline.warehouse import Warehouse
from resources.lake import DataLakeResource, SettingsResource

INGEST = [landing_inventory, ingest.surveillance_points, ingest.flights, ingest.trajectories,
          ingest.metar_observations, ingest.gfs_fields, ingest.enriched_trajectories]
CLUSTERING = [clustering.train_test_split, clustering.trajectory_distances, clustering.trajectory_clusters,
              clustering.cluster_classifier, clustering.clusters_have_enough_training_flights,
              clustering.classifier_accuracy_above_floor]


def _truth_config(lake: DataLake, clusters: pd.DataFrame) -> pd.Series:
    """Hidden LEMD configuration (North/South) of each clustered flight: same aircraft, overlapping time."""
    seg = pd.read_parquet(lake.table_path("flights", "2016-04"))[["flight_id", "icao24", "t_first_s", "t_last_s"]]
    truth = pd.read_parquet(lake.truth / "flights.parquet")[["icao24", "config", "first_time_s", "arrival_time_s"]]
    m = clusters.merge(seg, on="flight_id").merge(truth, on="icao24")
    m = m[(m["t_first_s"] <= m["arrival_time_s"] + 600) & (m["t_last_s"] >= m["first_time_s"] - 600)]
    assert m["flight_id"].is_unique and len(m) == len(clusters)
    return m.set_index("flight_id")["config"]


@pytest.mark.slow
def test_tiny_world_clusters_are_the_runway_configurations(tmp_path):
    generate_world(tmp_path, WorldSpec.tiny(seed=3))
    resources = {"lake": DataLakeResource(root=str(tmp_path)), "settings": SettingsResource(preset="ci")}
    with dg.DagsterInstance.ephemeral() as instance:
        assert dg.materialize(INGEST, partition_key="2016-04-01", resources=resources, instance=instance).success
        result = dg.materialize(CLUSTERING, resources=resources, instance=instance)
        assert result.success and all(e.passed for e in result.get_asset_check_evaluations())
        assert instance.get_dynamic_partitions(CLUSTERS.name) == ["LEBL-LEMD-c0", "LEBL-LEMD-c1"]
    lake = DataLake(tmp_path)
    clusters = Warehouse(lake).clusters()
    config = _truth_config(lake, clusters).reindex(clusters["flight_id"]).to_numpy()
    table = pd.crosstab(clusters["cluster_key"].to_numpy(), config)
    purity = table.max(axis=1).sum() / table.to_numpy().sum()
    assert purity >= 0.95 and table.shape == (2, 2)
    clf = load_classifier(Warehouse(lake).classifier_dir("LEBL-LEMD"))
    assert clf.metrics["accuracy_mean"] >= 0.9
