"""The tiny world's statistics against the published facts it is built from, and what downstream stages rely on."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
from metar import Metar

from pipeline.config import PAPER_BBOX
from pipeline.synth.geo import POINTS, haversine_m

LEMD_LAT, LEMD_LON = 40.4936, -3.5668


@pytest.fixture(scope="session")
def core(truth_flights) -> pd.DataFrame:
    return truth_flights[truth_flights["kind"] == "lebl_lemd"].reset_index(drop=True)


def test_counts_and_traffic_mix(core, truth_flights, tiny_world):
    assert len(core) == 40
    assert core["is_complete"].mean() >= 0.85
    others = truth_flights[truth_flights["kind"] != "lebl_lemd"]
    assert set(others["kind"]) >= {"lebl_other", "other_lemd", "lemd_lebl", "overflight"}
    assert tiny_world[1]["n_lebl_lemd"] == 40


def test_airborne_time_and_cruise_levels(core):
    minutes = core["airborne_s"] / 60.0
    assert minutes.between(50.0, 70.0).mean() >= 0.9
    assert set(core["cruise_ft"].unique()) <= {30000.0, 32000.0, 34000.0, 36000.0}  # even westbound levels
    assert core["cruise_ft"].mode().iloc[0] in (34000.0, 32000.0)
    assert (core["max_alt_ft"] <= core["cruise_ft"] + 1).all()


def test_north_share(core):
    share = (core["config"] == "North").mean()
    assert 0.70 <= share <= 0.90


def _metar_at(tiny_root, station="LEMD") -> pd.DataFrame:
    iem = pd.read_csv(tiny_root / "landing" / "metar" / f"{station}_2016-04.csv", na_values="M", keep_default_na=False)
    rows = []
    for valid, raw in zip(iem["valid"], iem["metar"], strict=True):
        v = pd.Timestamp(valid, tz="UTC")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                m = Metar.Metar(raw, month=v.month, year=v.year, strict=True)
            except Metar.ParserError:
                continue
        if m.wind_speed is None:
            continue  # NIL
        rows.append(dict(t=v.timestamp(), dir=m.wind_dir.value() if m.wind_dir else np.nan,
                         spd=m.wind_speed.value("KT"), gust=m.wind_gust.value("KT") if m.wind_gust else 0.0,
                         alti=m.press.value("IN"), vis=m.vis.value("SM") if m.vis else np.nan))
    return pd.DataFrame(rows).sort_values("t").reset_index(drop=True)


def test_configuration_predictable_from_destination_metar(core, tiny_root):
    """A simple classifier on the METAR wind at arrival recovers the configuration (5-fold CV ≥ 0.95).

    The feature is the reported wind's largest tailwind component on runways 32/36 (gusts included, VRB = 0);
    the classifier a decision stump that learns the threshold.
    """
    from sklearn.model_selection import cross_val_score
    from sklearn.tree import DecisionTreeClassifier

    from pipeline.synth.atmosphere import tailwind_kt

    met = _metar_at(tiny_root)
    idx = np.searchsorted(met["t"].to_numpy(), core["arrival_time_s"].to_numpy(), side="right") - 1
    x = met.iloc[idx]
    tw = np.where(x["dir"].isna(), 0.0, tailwind_kt(x["dir"].fillna(0.0), np.maximum(x["spd"], x["gust"])))
    feats = tw.reshape(-1, 1)
    y = (core["config"] == "South").to_numpy()
    acc = cross_val_score(DecisionTreeClassifier(max_depth=1, random_state=0), feats, y, cv=5).mean()
    assert acc >= 0.95


def _before_touchdown(traj, fid, t_arr, seconds):
    g = traj[traj["flight_id"] == fid]
    return g[(g["time_s"] <= t_arr) & (g["time_s"] >= t_arr - seconds)]


def test_each_configuration_follows_its_pattern(core, truth_traj):
    for _, f in core.iterrows():
        last = _before_touchdown(truth_traj, f["flight_id"], f["arrival_time_s"], 900.0)
        final = last[last["time_s"] >= f["arrival_time_s"] - 60.0]
        course = np.degrees(np.arctan2(np.sin(np.radians(final["track_deg"])).mean(),
                                       np.cos(np.radians(final["track_deg"])).mean())) % 360.0
        if f["config"] == "North":
            assert abs(course - 322.3) < 4.0, f["flight_id"]
            # U-shaped pattern: down the east side, base south-east of the field
            assert (last["lat_deg"] < 40.36).any() and (last.loc[last["lat_deg"] < 40.36, "lon_deg"] > -3.45).all()
        else:
            assert abs(course - 179.8) < 4.0, f["flight_id"]
            assert (last["lat_deg"] > POINTS["LEMD_18L"][0] - 0.01).all()  # straight in from the north


def test_configurations_separable_by_ndtw_ward_k2(core, truth_traj):
    """The clustering stage's view (paper §4.1): nDTW on positions inside the box until 5 km from LEMD, Ward, K=2."""
    from dtaidistance import dtw_ndim
    from scipy.cluster.hierarchy import fcluster, linkage

    b = PAPER_BBOX
    series, labels = [], []
    for _, f in core[core["is_complete"]].iterrows():
        g = truth_traj[truth_traj["flight_id"] == f["flight_id"]]
        g = g[(g["time_s"] >= f["departure_time_s"]) & (g["lon_deg"].between(b["lon_min"], b["lon_max"]))
              & (g["lat_deg"].between(b["lat_min"], b["lat_max"]))]
        near = np.flatnonzero(haversine_m(g["lon_deg"], g["lat_deg"], LEMD_LON, LEMD_LAT) < 5000.0)
        g = g.iloc[: near[0] + 1] if near.size else g
        series.append(np.ascontiguousarray(g[["lon_deg", "lat_deg"]].to_numpy(dtype=np.double)))
        labels.append(f["config"])
    d = dtw_ndim.distance_matrix_fast(series, ndim=2, compact=True, parallel=False)
    lengths = np.array([len(s) for s in series])
    iu = np.triu_indices(len(series), 1)
    nd = d / np.sqrt(2 * np.maximum(lengths[iu[0]], lengths[iu[1]]))
    k = fcluster(linkage(nd, method="ward"), 2, criterion="maxclust")
    labels = np.array(labels)
    purity = sum(max((labels[k == c] == "North").sum(), (labels[k == c] == "South").sum()) for c in (1, 2)) / len(labels)
    assert purity >= 0.95


def test_groundspeed_is_tas_plus_grib_wind_along_track(tiny_root, truth_traj):
    import xarray as xr
    from scipy.interpolate import RegularGridInterpolator

    from pipeline.weather.isa import pressure_hpa_from_alt_m

    files = sorted((tiny_root / "landing" / "gfs" / "2016-04").glob("*.grb2"))
    cubes, times = {"u": [], "v": []}, []
    for f in files:
        ds = xr.open_dataset(f, engine="cfgrib", backend_kwargs={"filter_by_keys": {"typeOfLevel": "isobaricInhPa"},
                                                                   "indexpath": ""})
        ds = ds.sortby("latitude").sortby("isobaricInhPa")
        times.append(pd.Timestamp(ds["valid_time"].values).tz_localize("UTC").timestamp())
        for k in cubes:
            cubes[k].append(ds[k].values)
        lev, lat, lon = ds["isobaricInhPa"].values, ds["latitude"].values, ((ds["longitude"].values + 180) % 360) - 180
    order = np.argsort(times)
    air = truth_traj[(truth_traj["alt_geo_m"] > 3000.0)].sample(3000, random_state=0)
    pts = np.column_stack([air["time_s"], pressure_hpa_from_alt_m(air["alt_baro_m"]), air["lat_deg"], air["lon_deg"]])
    wind = {k: RegularGridInterpolator((np.array(times)[order], lev, lat, lon), np.stack(v)[order])(pts)
            for k, v in cubes.items()}
    trk = np.radians(air["track_deg"].to_numpy())
    along = wind["u"] * np.sin(trk) + wind["v"] * np.cos(trk)
    excess = (air["gs_mps"] - air["tas_mps"]).to_numpy()
    assert np.corrcoef(along, excess)[0, 1] > 0.95
    assert np.median(np.abs(excess - along)) < 2.0  # m/s: crosswind and interpolation only


def test_pressure_altitude_carries_the_qnh_offset(core, truth_traj, tiny_root):
    """ADS-B/radar altitude is pressure altitude: at touchdown alt_baro − alt_geo ≈ −8.4 m per hPa above 1013."""
    met = _metar_at(tiny_root)
    rows = []
    for _, f in core.iterrows():
        g = truth_traj[truth_traj["flight_id"] == f["flight_id"]]
        j = np.searchsorted(g["time_s"].to_numpy(), f["arrival_time_s"]) - 1
        i = np.searchsorted(met["t"].to_numpy(), f["arrival_time_s"]) - 1
        rows.append((met["alti"].iloc[i] / 0.02953 - 1013.25, g["alt_baro_m"].iloc[j] - g["alt_geo_m"].iloc[j]))
    dq, dz = np.array(rows).T
    slope = np.polyfit(dq, dz, 1)[0]
    assert -9.5 < slope < -7.5
