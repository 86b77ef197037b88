"""The retraining chain's automation conditions, evaluated without a daemon (evaluate_automation_conditions).

A new month's ingest → the clustering chain → every cluster partition's training and OnePolicy → the forecast's
calibration → the report,
each step only once its upstream has settled.
"""

import dagster as dg

from assets.definitions import defs

CLUSTERING = {"train_test_split", "trajectory_distances", "trajectory_clusters", "cluster_classifier"}
MONTHLY = ["landing_inventory", "surveillance_points", "flights", "trajectories", "metar_observations",
           "gfs_fields", "enriched_trajectories"]


def materialize_events(instance, keys, partition=None):
    for key in keys:
        instance.report_runless_asset_event(dg.AssetMaterialization(asset_key=key, partition=partition))


def requested(result) -> dict[str, set]:
    """Asset key → requested partition keys (``{None}`` for an unpartitioned asset)."""
    graph = defs.get_repository_def().asset_graph
    out = {}
    for key in graph.get_all_asset_keys():
        if result.get_num_requested(key):
            out[key.to_user_string()] = set(result.get_requested_partitions(key))
    return out


def asset_keys(result_map) -> set[str]:
    return set(result_map)


def test_new_month_flows_to_clustering_then_training_then_report():
    graph = defs.get_repository_def().asset_graph
    training = {k.to_user_string() for k in graph.get_all_asset_keys() if graph.get(k).group_name == "training"}
    evaluation = {k.to_user_string() for k in graph.get_all_asset_keys() if graph.get(k).group_name == "evaluation"}
    with dg.instance_for_test() as instance:
        first = dg.evaluate_automation_conditions(defs=defs, instance=instance)
        assert not asset_keys(requested(first)), "nothing to do before any month is ingested"

        materialize_events(instance, MONTHLY, partition="2016-04-01")
        after_ingest = dg.evaluate_automation_conditions(defs=defs, instance=instance, cursor=first.cursor)
        got = asset_keys(requested(after_ingest))
        assert CLUSTERING <= got, got
        assert not (got & (training | evaluation)), "training/report must wait for the clustering run"

        instance.add_dynamic_partitions("clusters", ["LEBL-LEMD-c0", "LEBL-LEMD-c1"])
        materialize_events(instance, sorted(CLUSTERING))
        after_clustering = dg.evaluate_automation_conditions(defs=defs, instance=instance, cursor=after_ingest.cursor)
        got = requested(after_clustering)
        assert got.get("bc_cluster_policy") == {"LEBL-LEMD-c0", "LEBL-LEMD-c1"}, got
        assert "bc_one_policy" in got
        assert not (asset_keys(got) & evaluation), "the report waits for the policies"

        for key in ("LEBL-LEMD-c0", "LEBL-LEMD-c1"):
            materialize_events(instance, ["bc_cluster_policy"], partition=key)
        materialize_events(instance, ["bc_one_policy"])
        after_bc = dg.evaluate_automation_conditions(defs=defs, instance=instance, cursor=after_clustering.cursor)
        got = requested(after_bc)
        assert got.get("cluster_policy") == {"LEBL-LEMD-c0", "LEBL-LEMD-c1"} and "one_policy" in got, got

        for key in ("LEBL-LEMD-c0", "LEBL-LEMD-c1"):
            materialize_events(instance, ["cluster_policy"], partition=key)
        materialize_events(instance, ["one_policy"])
        after_training = dg.evaluate_automation_conditions(defs=defs, instance=instance, cursor=after_bc.cursor)
        got = asset_keys(requested(after_training))
        assert got == {"forecast_calibration"}, got  # the calibration first, on the new policies
        materialize_events(instance, ["forecast_calibration"])
        after_calibration = dg.evaluate_automation_conditions(defs=defs, instance=instance,
                                                              cursor=after_training.cursor)
        got = asset_keys(requested(after_calibration))
        assert "predictions" in got or "prediction_metrics" in got, got
        assert not (got & (training | CLUSTERING | {"forecast_calibration"}))
