"""routes.yaml and DATA_ROOT: defaults, and one clear error per bad configuration."""

import pytest

from assets.settings import Environment
from pipeline.config import ConfigError, default_routes_yaml, load_routes, route_by_name
from pipeline.lake import DataLake, LakeError, month_of_partition_key, partition_key_of_month
from resources.lake import DataLakeResource, SettingsResource


def write(tmp_path, text):
    p = tmp_path / "routes.yaml"
    p.write_text(text)
    return p


def test_default_routes_are_the_papers(tmp_path):
    (route,) = load_routes(write(tmp_path, default_routes_yaml()))
    assert route.name == "LEBL-LEMD"
    assert route.origin.icao == "LEBL" and route.destination.icao == "LEMD"
    # coordinates come from the airport database, not typed in
    assert abs(route.destination.lat_deg - 40.49) < 0.05 and abs(route.destination.lon_deg + 3.57) < 0.05
    assert (route.bbox.lon_min, route.bbox.lon_max, route.bbox.lat_min, route.bbox.lat_max) == (
        -3.7038, 2.9504, 39.9864, 41.4)
    assert route.arrival_radius_m == 5000.0 and route.dt_s == 5.0
    assert route.bbox.contains(route.destination.lon_deg, route.destination.lat_deg)
    assert route_by_name([route], "LEBL-LEMD") is route


def test_origin_any(tmp_path):
    (route,) = load_routes(write(tmp_path, "routes:\n  - {name: ANY-LEMD, origin: any, destination: lemd}\n"))
    assert route.origin is None and route.origin_icao == "any" and route.destination.icao == "LEMD"


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("routes:\n  - {origin: LEBL, destination: XXXX}\n", "unknown ICAO airport code 'XXXX'"),
        ("routes:\n  - {origin: LEBL}\n", "missing required key 'destination'"),
        ("routes: [\n", "cannot read routes file"),
        ("just text\n", "top-level 'routes:' list"),
        ("routes:\n  - {origin: LEBL, destination: LEMD, dt: 5}\n", "unknown key(s) ['dt']"),
        ("routes:\n  - {origin: LEBL, destination: LEMD, dt_s: -5}\n", "must be positive"),
        ("routes:\n  - {name: 'A,B', origin: LEBL, destination: LEMD}\n", "must not contain commas"),
    ],
)
def test_bad_routes_name_file_and_problem(tmp_path, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_routes(path)
    assert str(path) in str(exc.value) and fragment in str(exc.value)


def test_missing_routes_file(tmp_path):
    with pytest.raises(ConfigError, match="routes file not found"):
        load_routes(tmp_path / "routes.yaml")


def test_missing_data_root(tmp_path):
    with pytest.raises(LakeError, match="does not exist"):
        DataLakeResource(root=str(tmp_path / "nope")).lake()


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        SettingsResource(preset="fast").checked_preset()
    with pytest.raises(ValueError, match="PRESET: unknown preset 'fast'"):
        Environment.read({"PRESET": "fast"})


def test_every_stage_defines_every_preset():
    """One registry: each stage's config builds every preset name, and an unknown name is refused everywhere."""
    from pipeline.cluster.config import PRESETS as CLUSTER
    from pipeline.evaluate.config import PRESETS as EVALUATION
    from pipeline.gail.config import PRESETS as GAIL
    from pipeline.ingest.config import PRESETS as INGEST
    from pipeline.presets import PRESET_NAMES, PresetError, load_preset

    for registry in (CLUSTER, EVALUATION, GAIL, INGEST):
        assert tuple(registry) == PRESET_NAMES
    assert load_preset("ci").gail.n_iterations < load_preset("paper").gail.n_iterations
    with pytest.raises(PresetError, match="unknown preset 'fast'"):
        load_preset("fast")


def test_partition_key_round_trip(tmp_path):
    assert month_of_partition_key("2016-04-01") == "2016-04" == month_of_partition_key(partition_key_of_month("2016-04"))
    with pytest.raises(ValueError):
        partition_key_of_month("2016-13")
    lake = DataLake(tmp_path)
    (lake.radar_dir("2016-04")).mkdir(parents=True)
    (lake.radar_dir("2016-04") / "a.parquet").write_bytes(b"x")
    (lake.gfs_dir("2016-05")).mkdir(parents=True)  # empty month folder is not a landing month
    assert lake.landing_months() == ["2016-04"]
    assert not lake.is_month_complete("2016-04")


def test_training_window_selects_the_last_months(tmp_path):
    for month in ("2016-03", "2016-04", "2016-05"):
        p = DataLake(tmp_path).table_path("enriched_trajectories", month)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    (p.parent / "notes.parquet").write_bytes(b"x")  # not a month file
    assert [f.stem for f in DataLake(tmp_path).monthly_tables("enriched_trajectories")] == ["2016-03", "2016-04", "2016-05"]
    window = DataLakeResource(root=str(tmp_path), training_window_months=2).lake()
    assert [f.stem for f in window.monthly_tables("enriched_trajectories")] == ["2016-04", "2016-05"]
    with pytest.raises(ValueError, match="training_window_months"):
        DataLake(tmp_path, -1)
