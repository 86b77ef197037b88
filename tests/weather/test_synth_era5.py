"""The synthetic world's ERA5 option: GRIB1 with ECMWF short names, members and padding, whose cube agrees
with the same world's GFS cube (one analytic weather field)."""

from pathlib import Path

import eccodes as ec
import numpy as np
import pytest

from pipeline.config import load_routes
from pipeline.ingest.grib import build_weather_cube, grib_message_spans, routes_area
from pipeline.lake import DataLake
from pipeline.synth.__main__ import main as synth_main
from pipeline.synth.era5 import ERA5_NUMBERS, MEMBER_SHIFT, MEMBER_SIGN
from pipeline.weather.cube import ISOBARIC_FEATURES, SURFACE_FEATURES

MONTH = "2016-04"
CUBE_TO_SHORT = {"t_k": "t", "r_pct": "r", "u_mps": "u", "v_mps": "v", "sp_pa": "sp", "gust_mps": "gust"}


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    """A one-day world (same seed) written once with GFS and once with ERA5 weather, through the CLI."""
    roots = {}
    for fmt in ("gfs", "era5"):
        roots[fmt] = tmp_path_factory.mktemp(fmt)
        argv = ["--days", "1", "--flights", "4", "--other-per-day", "2", "--seed", "0", "--weather-format", fmt]
        assert synth_main([*argv, "--out", str(roots[fmt])]) == 0
    return roots


@pytest.fixture(scope="module")
def gfs_cube(worlds):
    lake = DataLake(worlds["gfs"])
    area = routes_area([r.bbox for r in load_routes(lake.routes_path)])
    return build_weather_cube(lake.weather_files(MONTH, "gfs"), area).cube, area


def test_era5_world_writes_padded_grib1_with_ecmwf_names_and_members(worlds):
    lake = DataLake(worlds["era5"])
    files = lake.weather_files(MONTH, "era5")
    assert [p.name for p in files] == ["era5_pl_20160401.grib", "era5_sfc_20160401.grib"]
    assert lake.weather_files(MONTH, "gfs") == [] and not (lake.landing / "gfs").exists()
    for path in files:
        spans = grib_message_spans(path)
        gaps = {b.offset - (a.offset + a.length) for a, b in zip(spans, spans[1:], strict=False)}
        assert {s.edition for s in spans} == {1} and all((s.length + g) % 120 == 0 for s, g in zip(spans, gaps,
                                                                                                    strict=False))
        assert max(gaps) > 0  # zero padding between messages, as ECMWF writes it
    seen = set()
    with open(files[1], "rb") as fh:  # single levels
        while (h := ec.codes_grib_new_from_file(fh)) is not None:
            seen.add((ec.codes_get(h, "shortName"), ec.codes_get(h, "typeOfLevel"), ec.codes_get(h, "number"),
                      ec.codes_get(h, "centre")))
            ec.codes_release(h)
    assert seen == {(s, "surface", n, "ecmf") for s in ("sp", "10fg") for n in ERA5_NUMBERS}


@pytest.mark.parametrize("ensemble", ["control", "mean", "member:2"])
def test_era5_world_cube_agrees_with_the_gfs_cube(worlds, gfs_cube, ensemble):
    gfs, area = gfs_cube
    lake = DataLake(worlds["era5"])
    built = build_weather_cube(lake.weather_files(MONTH, "era5"), area, source="era5", ensemble=ensemble)
    era5 = built.cube
    assert built.counts["ensemble_members_max"] == 3 and built.counts["valid_times_without_surface"] == 0
    assert era5.time_s.size == 9  # 00…21 UTC every 3 h and the next 00 UTC, as the GFS files
    for c in ("time_s", "level_hpa", "lat_deg", "lon_deg"):
        assert np.array_equal(getattr(era5, c), getattr(gfs, c)), c
    sign = MEMBER_SIGN[int(ensemble[7:])] if ensemble.startswith("member:") else 0.0
    for name in ISOBARIC_FEATURES + SURFACE_FEATURES:
        a = era5.isobaric[name] if name in ISOBARIC_FEATURES else era5.surface[name]
        b = gfs.isobaric[name] if name in ISOBARIC_FEATURES else gfs.surface[name]
        span = float(b.max() - b.min())
        # both files use 16-bit packing: values agree to a few quantisation steps of each field's range
        np.testing.assert_allclose(a, b + sign * MEMBER_SHIFT[CUBE_TO_SHORT[name]], rtol=0, atol=1e-4 * span,
                                   err_msg=f"{name} ({ensemble})")


def test_era5_landing_folder_layout(worlds):
    lake = DataLake(worlds["era5"])
    assert lake.weather_dir(MONTH, "era5") == Path(worlds["era5"]).resolve() / "landing" / "era5" / MONTH
