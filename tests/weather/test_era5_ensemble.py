"""ERA5 as a weather source, ensemble members chosen (never folded into time), cfgrib's messages counted.

The real ERA5 sample (tests/data, ECMWF GRIB1 with members) is refused with its true reason; its members
are resolved exactly as eccodes decodes them. ERA5-style files written by the project carry an analytic
field that the cube must reproduce for every ensemble choice.
"""

from datetime import datetime
from pathlib import Path

import eccodes as ec
import numpy as np
import pytest

from pipeline.config import BoundingBox
from pipeline.ingest.grib import GribFileError, build_weather_cube
from pipeline.ingest.grib_cfgrib import _open, _time_major, read_weather_file
from pipeline.ingest.grib_sources import WEATHER_SOURCES, select_ensemble
from pipeline.lake import WEATHER_SOURCES as LAKE_SOURCES
from pipeline.lake import DataLake
from pipeline.weather.grib_write import era5_file_name, write_era5_grib1, write_gfs_grib2

DATA = Path(__file__).resolve().parents[1] / "data"
ERA5_REAL = DATA / "era5-levels-members-2times.grib"
AREA = BoundingBox(-3.7, 2.95, 39.99, 41.4)
LATS, LONS = np.arange(42.5, 38.99, -0.5), np.arange(-5.0, 4.01, 0.5)
LEVELS = np.array([1000.0, 850.0, 500.0, 250.0])
HOURS = (0, 6, 12)
NUMBERS = (0, 1, 2)
SHIFT = {0: 0.0, 1: 1.0, 2: -1.0}
"""Member n is the control shifted by SHIFT[n] (·10 for sp): the members' mean is the control."""
OFFSETS = {"t": 0.0, "r": -230.0, "u": -270.0, "v": -275.0}


def analytic(lon, lat, level_hpa, hours, k=0.0):
    return 200.0 + k + 0.1 * lon + 1.0 * lat + 0.05 * level_hpa + 0.25 * hours


def analytic_sp(lon, lat, hours):
    return 95000.0 + 40.0 * lon - 30.0 * lat + 10.0 * hours


def analytic_gust(lon, lat, hours):
    return 10.0 + 0.02 * lon + 0.2 * lat + 0.1 * hours


def _era5_fields(numbers=NUMBERS):
    h, m, lev, la, lo = np.meshgrid(np.array(HOURS, float), [SHIFT[n] for n in numbers], LEVELS, LATS, LONS,
                                    indexing="ij")
    iso = {name: analytic(lo, la, lev, h, k) + m for name, k in OFFSETS.items()}
    h2, m2, la2, lo2 = np.meshgrid(np.array(HOURS, float), [SHIFT[n] for n in numbers], LATS, LONS, indexing="ij")
    return iso, {"sp": analytic_sp(lo2, la2, h2) + 10.0 * m2, "gust": analytic_gust(lo2, la2, h2) + m2}


def write_era5_day(folder: Path, numbers=NUMBERS, gust="10fg", split=True) -> list[Path]:
    """One day as ERA5 delivers it: pressure levels and single levels in two files (or one)."""
    iso, sfc = _era5_fields(numbers)
    day = datetime(2016, 4, 1)
    kw = dict(valid_times=[day.replace(hour=h) for h in HOURS], lats_deg=LATS, lons_deg=LONS, numbers=numbers,
              gust_short_name=gust)
    if not split:
        return [write_era5_grib1(folder / era5_file_name("all", day), levels_hpa=LEVELS, isobaric=iso, surface=sfc,
                                 **kw)]
    return [write_era5_grib1(folder / era5_file_name("pl", day), levels_hpa=LEVELS, isobaric=iso, **kw),
            write_era5_grib1(folder / era5_file_name("sfc", day), surface=sfc, **kw)]


def _expected(cube, shift):
    lon, lat = np.meshgrid(cube.lon_deg, cube.lat_deg)
    hours = (cube.time_s - cube.time_s[0]) / 3600.0
    t = np.stack([np.stack([analytic(lon, lat, p, h) for p in cube.level_hpa]) for h in hours]) + shift
    sp = np.stack([analytic_sp(lon, lat, h) for h in hours]) + 10.0 * shift
    gust = np.stack([analytic_gust(lon, lat, h) for h in hours]) + shift
    return t, sp, gust


# ---- the real ERA5 sample ------------------------------------------------------------------------------------
@pytest.mark.parametrize("source", ["era5", "gfs"])
def test_the_real_era5_sample_is_refused_for_the_fields_it_lacks_never_as_corrupt(source):
    with pytest.raises(GribFileError) as err:
        build_weather_cube([ERA5_REAL], AREA, source=source)
    msg = str(err.value)
    gust = "10fg|i10fg" if source == "era5" else "gust"
    assert msg.startswith(f"{ERA5_REAL}: missing isobaricInhPa field(s) ['r', 'u', 'v'] (present: ['t', 'z']) and "
                          f"surface field(s) ['sp', '{gust}']"), msg
    assert "corrupt" not in msg and "not a GRIB" not in msg and "truncated" not in msg


def _eccodes_t(path: Path, level: int) -> dict[tuple[int, int], np.ndarray]:
    """(dataTime, number) → t at ``level`` decoded by eccodes directly, north row first."""
    out = {}
    with open(path, "rb") as fh:
        while (h := ec.codes_grib_new_from_file(fh)) is not None:
            try:
                if ec.codes_get(h, "shortName") == "t" and ec.codes_get(h, "level") == level:
                    vals = ec.codes_get_values(h).reshape(ec.codes_get(h, "Nj"), ec.codes_get(h, "Ni"))
                    out[(ec.codes_get(h, "dataTime"), ec.codes_get(h, "number"))] = vals
            finally:
                ec.codes_release(h)
    return out


@pytest.mark.parametrize("ensemble", ["control", "member:3", "mean"])
def test_the_real_era5_members_are_chosen_not_folded_into_time(ensemble):
    direct = _eccodes_t(ERA5_REAL, 850)
    assert sorted({n for _, n in direct}) == list(range(10)) and sorted({t for t, _ in direct}) == [0, 1200]
    ds = _open(ERA5_REAL, {"typeOfLevel": "isobaricInhPa"}, None)
    try:
        da = ds["t"].sel(isobaricInhPa=850.0)
        arr, valid_s, numbers, holes = _time_major(da, ("latitude", "longitude"), ensemble, "t")
    finally:
        ds.close()
    assert numbers == tuple(range(10)) and holes == 0
    assert arr.shape == (2, 61, 120)  # two valid times, not 2 × 10
    assert np.diff(valid_s).tolist() == [12 * 3600.0]
    for i, hhmm in enumerate((0, 1200)):
        if ensemble == "mean":
            want = np.mean([direct[(hhmm, n)] for n in range(10)], axis=0)
        else:
            want = direct[(hhmm, 0 if ensemble == "control" else 3)]
        np.testing.assert_allclose(arr[i], want, rtol=1e-6)


# ---- ERA5-style files with an analytic field ---------------------------------------------------------------
@pytest.fixture(scope="module")
def era5_day(tmp_path_factory):
    return write_era5_day(tmp_path_factory.mktemp("era5"))


@pytest.mark.parametrize(("ensemble", "shift"), [("control", 0.0), ("mean", 0.0), ("member:1", 1.0),
                                                  ("member:2", -1.0)])
def test_era5_split_files_give_the_analytic_cube_for_each_member_choice(era5_day, ensemble, shift):
    built = build_weather_cube(era5_day, AREA, source="era5", ensemble=ensemble)
    c = built.cube
    assert built.source == "era5" and built.ensemble == ensemble
    assert c.time_s.size == 3 and built.counts["valid_times"] == 3 and built.counts["duplicate_valid_time"] == 0
    assert built.counts["files_with_members"] == 2 and built.counts["ensemble_members_max"] == 3
    assert [(f["groups"], f["members"], f["ensemble"]) for f in built.files] == [("isobaric", 3, ensemble),
                                                                                ("surface", 3, ensemble)]
    assert np.array_equal(c.level_hpa, np.sort(LEVELS))
    t, sp, gust = _expected(c, shift)
    np.testing.assert_allclose(c.isobaric["t_k"], t, rtol=0, atol=0.01)  # 16-bit packing over a ~70 K range
    np.testing.assert_allclose(c.surface["sp_pa"], sp, rtol=0, atol=1.0)
    np.testing.assert_allclose(c.surface["gust_mps"], gust, rtol=0, atol=1e-3)


def test_era5_one_file_with_both_groups_and_the_instantaneous_gust(tmp_path):
    paths = write_era5_day(tmp_path, numbers=(0,), gust="i10fg", split=False)
    built = build_weather_cube(paths, AREA, source="era5")
    assert built.files[0]["groups"] == "isobaric+surface" and built.counts["files_with_members"] == 0
    assert built.files[0]["ensemble"] == "deterministic"
    t, sp, gust = _expected(built.cube, 0.0)
    np.testing.assert_allclose(built.cube.surface["gust_mps"], gust, rtol=0, atol=1e-3)
    np.testing.assert_allclose(built.cube.isobaric["t_k"], t, rtol=0, atol=0.01)


def test_era5_refusals_name_the_file_and_what_is_missing(era5_day, tmp_path):
    with pytest.raises(GribFileError, match=r"era5_pl_20160401\.grib: field 't': no ensemble number 5 .* the file "
                                            r"has \[0, 1, 2\]"):
        build_weather_cube(era5_day, AREA, source="era5", ensemble="member:5")
    with pytest.raises(GribFileError, match=r"no file has the surface fields \['sp', '10fg\|i10fg'\] \(era5 source\)"):
        build_weather_cube(era5_day[:1], AREA, source="era5")
    iso, sfc = _era5_fields((0,))
    only_sp = write_era5_grib1(tmp_path / "sp_only.grib", valid_times=[datetime(2016, 4, 1)], lats_deg=LATS,
                               lons_deg=LONS, surface={"sp": sfc["sp"][:1]})
    with pytest.raises(GribFileError, match=r"sp_only\.grib: missing isobaricInhPa field\(s\) \['t', 'r', 'u', 'v'\] "
                                            r"\(present: \[\]\) and surface field\(s\) \['10fg\|i10fg'\] \(present: "
                                            r"\['sp'\]\)"):
        build_weather_cube([era5_day[0], only_sp], AREA, source="era5")
    # A member-only file (no control) with the default choice says which choices would work.
    member_only = write_era5_day(tmp_path / "m", numbers=(2,))
    with pytest.raises(GribFileError, match=r"holds only ensemble member 2, no control .* 'member:2' or 'mean'"):
        build_weather_cube(member_only, AREA, source="era5")
    assert build_weather_cube(member_only, AREA, source="era5", ensemble="member:2").counts["valid_times"] == 3


def test_era5_valid_times_missing_from_one_group_are_counted(era5_day, tmp_path):
    iso, sfc = _era5_fields()
    later = write_era5_grib1(tmp_path / "era5_sfc_late.grib", valid_times=[datetime(2016, 4, 1, 18)], lats_deg=LATS,
                             lons_deg=LONS, numbers=NUMBERS, surface={k: v[:1] for k, v in sfc.items()})
    built = build_weather_cube([*era5_day, later], AREA, source="era5")
    assert built.counts["valid_times"] == 3 and built.counts["valid_times_without_isobaric"] == 1
    assert built.counts["valid_times_without_surface"] == 0


def test_select_ensemble_and_the_lake_folders(tmp_path):
    arr = np.arange(12.0).reshape(3, 4)
    assert select_ensemble(arr, [0, 1, 2], "member:2", "x").tolist() == [8.0, 9.0, 10.0, 11.0]
    assert select_ensemble(arr, [0, 1, 2], "mean", "x").tolist() == [4.0, 5.0, 6.0, 7.0]
    with pytest.raises(ValueError, match="ensemble must be 'control', 'mean' or 'member:N'"):
        select_ensemble(arr, [0, 1, 2], "members", "x")
    assert set(LAKE_SOURCES) == set(WEATHER_SOURCES)
    lake = DataLake(tmp_path)
    write_era5_day(lake.weather_dir("2016-04", "era5"))
    assert [p.name for p in lake.weather_files("2016-04", "era5")] == ["era5_pl_20160401.grib", "era5_sfc_20160401.grib"]
    assert lake.weather_files("2016-04", "gfs") == [] and lake.weather_dir("2016-04") == lake.gfs_dir("2016-04")
    with pytest.raises(ValueError, match="unknown weather source 'ecmwf'"):
        lake.weather_dir("2016-04", "ecmwf")


# ---- GFS ensemble GRIB2 and cfgrib's messages ----------------------------------------------------------------
def _gfs_file(path: Path, numbers=None, extra_surface_step_h=None) -> Path:
    """A small GFS GRIB2 file; with ``numbers``, every message repeated per member (PDT 4.1, shifted values);
    with ``extra_surface_step_h``, an orography message at another step, which cfgrib skips with a traceback."""
    lev, la, lo = np.meshgrid(LEVELS, LATS, LONS, indexing="ij")
    iso = {name: analytic(lo, la, lev, 0.0, k) for name, k in OFFSETS.items()}
    sfc = {"sp": analytic_sp(lo[0], la[0], 0.0), "gust": analytic_gust(lo[0], la[0], 0.0)}
    write_gfs_grib2(path, reference_time=datetime(2016, 4, 1), step_h=0, lats_deg=LATS, lons_deg=LONS,
                    levels_hpa=LEVELS, isobaric=iso, surface=sfc, bits_per_value=24)
    handles = []
    with open(path, "rb") as fh:
        while (h := ec.codes_grib_new_from_file(fh)) is not None:
            handles.append(h)
    out = []
    for h in handles:
        for n in numbers or ():
            m = ec.codes_clone(h)
            ec.codes_set(m, "productDefinitionTemplateNumber", 1)
            ec.codes_set(m, "perturbationNumber", n)
            ec.codes_set(m, "numberOfForecastsInEnsemble", len(numbers))
            scale = 10.0 if ec.codes_get(m, "parameterCategory") == 3 else 1.0
            ec.codes_set_values(m, ec.codes_get_values(m) + scale * SHIFT[n])
            out.append(m)
    if extra_surface_step_h is not None:
        m = ec.codes_clone(handles[0])
        ec.codes_set(m, "parameterNumber", 5)
        ec.codes_set(m, "forecastTime", extra_surface_step_h)
        out.append(m)
    with open(path, "wb" if numbers else "ab") as fh:
        for m in out:
            ec.codes_write(m, fh)
    for h in handles + out:
        ec.codes_release(h)
    return path


@pytest.mark.parametrize("reader", ["cfgrib", "eccodes"])
def test_gfs_ensemble_members_are_chosen_by_both_readers(tmp_path, reader):
    path = _gfs_file(tmp_path / "gefs.grb2", numbers=NUMBERS)
    for ensemble, shift in (("control", 0.0), ("member:1", 1.0), ("mean", 0.0)):
        built = build_weather_cube([path], AREA, reader=reader, ensemble=ensemble)
        assert built.cube.time_s.size == 1 and built.counts["duplicate_valid_time"] == 0
        assert built.files[0]["members"] == 3
        lon, lat = np.meshgrid(built.cube.lon_deg, built.cube.lat_deg)
        np.testing.assert_allclose(built.cube.isobaric["t_k"][0, 0], analytic(lon, lat, 250.0, 0.0) + shift, atol=1e-4)
        np.testing.assert_allclose(built.cube.surface["sp_pa"][0], analytic_sp(lon, lat, 0.0) + 10 * shift, atol=0.01)


def test_cfgrib_skipping_a_variable_is_counted_not_printed(tmp_path, capfd):
    path = _gfs_file(tmp_path / "with-orography.grb2", extra_surface_step_h=6)
    fields = read_weather_file(path)
    built = build_weather_cube([path], AREA)
    out, err = capfd.readouterr()
    assert "skipping variable" not in err + out and "Traceback" not in err + out
    assert fields.notes["cfgrib_skipped_variable"] == 1 and "orog" in fields.note_samples[0]
    assert built.counts["cfgrib_skipped_variable"] == 1
    assert built.notes[0].startswith("with-orography.grb2: skipping variable")
    lon, lat = np.meshgrid(built.cube.lon_deg, built.cube.lat_deg)
    np.testing.assert_allclose(built.cube.surface["gust_mps"][0], analytic_gust(lon, lat, 0.0), atol=1e-4)


def test_era5_forecast_gust_with_missing_steps_is_joined_at_its_valid_times(tmp_path):
    """ERA5's 10fg is a maximum over the last hour of 06/18 UTC forecasts: cfgrib puts it on a time × step grid
    whose slots without a message (here 18 UTC + 2 h) are holes, not missing data."""
    hours = (7, 8, 19)
    base_step = {7: (600, 1), 8: (600, 2), 19: (1800, 1)}
    day = datetime(2016, 4, 1)
    kw = dict(valid_times=[day.replace(hour=x) for x in hours], lats_deg=LATS, lons_deg=LONS)
    h3, _, lev3, la3, lo3 = np.meshgrid(np.array(hours, float), [0.0], LEVELS, LATS, LONS, indexing="ij")
    iso = {name: analytic(lo3, la3, lev3, h3, k) for name, k in OFFSETS.items()}
    h2, _, la2, lo2 = np.meshgrid(np.array(hours, float), [0.0], LATS, LONS, indexing="ij")
    sfc = {"sp": analytic_sp(lo2, la2, h2), "gust": analytic_gust(lo2, la2, h2)}
    pl = write_era5_grib1(tmp_path / "pl.grib", levels_hpa=LEVELS, isobaric=iso, **kw)
    analysis = write_era5_grib1(tmp_path / "analysis.grib", surface=sfc, **kw)
    sfc_path = tmp_path / "sfc.grib"
    with open(analysis, "rb") as fin, open(sfc_path, "wb") as fout:
        while (m := ec.codes_grib_new_from_file(fin)) is not None:
            if ec.codes_get(m, "shortName") == "10fg":
                base, step = base_step[ec.codes_get(m, "dataTime") // 100]
                ec.codes_set(m, "dataTime", base)
                ec.codes_set(m, "stepType", "max")
                ec.codes_set(m, "startStep", step - 1)
                ec.codes_set(m, "endStep", step)
            ec.codes_write(m, fout)
            ec.codes_release(m)
    analysis.unlink()
    built = build_weather_cube([pl, sfc_path], AREA, source="era5")
    c = built.cube
    assert ((c.time_s - c.time_s[0]) / 3600.0).tolist() == [0.0, 1.0, 12.0]
    assert built.counts["time_step_slots_without_message"] == 1 and built.counts["valid_times_without_surface"] == 0
    lon, lat = np.meshgrid(c.lon_deg, c.lat_deg)
    want = np.stack([analytic_gust(lon, lat, x) for x in hours])
    np.testing.assert_allclose(c.surface["gust_mps"], want, rtol=0, atol=1e-3)


def test_era5_parallel_decoding_gives_the_same_cube_and_counts(era5_day):
    one = build_weather_cube(era5_day, AREA, source="era5", ensemble="member:2")
    two = build_weather_cube(era5_day, AREA, source="era5", ensemble="member:2", workers=2)
    for k, v in one.cube.isobaric.items():
        assert np.array_equal(v, two.cube.isobaric[k]), k
    for k, v in one.cube.surface.items():
        assert np.array_equal(v, two.cube.surface[k]), k
    assert dict(one.counts) == dict(two.counts) and one.files == two.files
