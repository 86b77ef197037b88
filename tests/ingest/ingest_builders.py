"""Builders for small ingest inputs made in the tests themselves: OpenSky-layout tracks, METAR archives,
analytic GRIB2 fields and a complete temporary data lake."""

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.airports import airport
from pipeline.config import default_routes_yaml
from pipeline.weather.grib_write import write_gfs_grib2

T_APRIL = datetime(2016, 4, 1, tzinfo=UTC).timestamp()
LEVELS_HPA = np.array([1000.0, 925.0, 850.0, 700.0, 600.0, 500.0, 400.0, 300.0, 250.0, 200.0])


def linear_track(icao24, callsign, t_start_s, lon0, lat0, lon1, lat1, duration_s, period_s=4.0, alt0_m=500.0,
                 alt1_m=9000.0, rng=None, jitter_s=0.0, land_elev_m=None):
    """OpenSky-layout points moving at constant velocity from (lon0, lat0) to (lon1, lat1).

    The altitude climbs linearly from ``alt0_m`` to ``alt1_m``; with ``land_elev_m`` it climbs over the first
    30 % of the time, cruises and descends from 60 % to ``land_elev_m`` at the end (a straight-in landing)."""
    n = int(duration_s // period_s) + 1
    t = t_start_s + np.arange(n) * period_s
    if jitter_s and rng is not None:
        t = t + rng.uniform(-jitter_s, jitter_s, n)
        t[0], t[-1] = t_start_s, t_start_s + (n - 1) * period_s
    f = (t - t[0]) / (t[-1] - t[0])
    alt = alt0_m + f * (alt1_m - alt0_m)
    if land_elev_m is not None:
        alt = np.where(f < 0.3, alt0_m + f / 0.3 * (alt1_m - alt0_m),
                       np.where(f < 0.6, alt1_m, alt1_m + (f - 0.6) / 0.4 * (land_elev_m - alt1_m)))
    return pd.DataFrame({
        "time": t, "icao24": icao24, "lat": lat0 + f * (lat1 - lat0), "lon": lon0 + f * (lon1 - lon0),
        "velocity": 200.0, "heading": 240.0, "vertrate": 0.0, "callsign": f"{callsign:<8}",
        "onground": False, "baroaltitude": alt, "geoaltitude": np.nan,
    })


def lebl_lemd_track(icao24="34510a", callsign="IBE1234", t_start_s=T_APRIL + 3600, **kw):
    lebl, lemd = airport("LEBL"), airport("LEMD")
    kw.setdefault("land_elev_m", lemd.elevation_m)
    return linear_track(icao24, callsign, t_start_s, lebl.lon_deg + 0.02, lebl.lat_deg, lemd.lon_deg + 0.01,
                        lemd.lat_deg, 3000.0, **kw)


def analytic(lon, lat, level_hpa, hours, k=0.0):
    """A field linear in lon, lat, level and time."""
    return 200.0 + k + 0.1 * lon + 1.0 * lat + 0.05 * level_hpa + 0.25 * hours


def analytic_surface(lon, lat, hours):
    return 95000.0 + 40.0 * lon - 30.0 * lat + 10.0 * hours


def analytic_gust(lon, lat, hours):
    return 10.0 + 0.02 * lon + 0.2 * lat + 0.1 * hours


ISOBARIC_OFFSETS = {"t": 0.0, "r": -230.0, "u": -270.0, "v": -275.0}
"""Offsets that put r (%), u and v (m/s) of the analytic field in plausible ranges."""


def write_analytic_gfs(folder: Path, hours=(0, 6, 12), lats=None, lons=None, day=datetime(2016, 4, 1)) -> list[Path]:
    """GFS-like files with analytic t/r/u/v/sp/gust, one file per valid time (24-bit packing)."""
    lats = np.arange(42.5, 38.99, -0.5) if lats is None else lats
    lons = np.arange(-5.0, 4.01, 0.5) if lons is None else lons
    paths = []
    for h in hours:
        lev, la, lo = np.meshgrid(LEVELS_HPA, lats, lons, indexing="ij")
        hours_since = h
        iso = {name: analytic(lo, la, lev, hours_since, k) for name, k in ISOBARIC_OFFSETS.items()}
        sf = {"sp": analytic_surface(lo[0], la[0], hours_since), "gust": analytic_gust(lo[0], la[0], hours_since)}
        paths.append(write_gfs_grib2(folder / f"gfs_4_{day:%Y%m%d}_{h:02d}00_000.grb2", reference_time=day.replace(hour=h),
                                     step_h=0, lats_deg=lats, lons_deg=lons, levels_hpa=LEVELS_HPA, isobaric=iso,
                                     surface=sf, bits_per_value=24))
    return paths


def metar_iem_csv(path: Path, station="LEMD", start=datetime(2016, 4, 1), hours=26, extra_lines=()):
    """IEM 3-column archive with half-hourly reports."""
    lines = ["station,valid,metar"]
    for i in range(hours * 2):
        t = pd.Timestamp(start) + pd.Timedelta(minutes=30 * i)
        wind = "VRB02KT" if i % 5 == 0 else f"{(200 + 10 * (i % 7)):03d}{8 + i % 6:02d}KT"
        lines.append(f"{station},{t:%Y-%m-%d %H:%M},{station} {t:%d%H%M}Z {wind} CAVOK 15/05 Q1015 NOSIG")
    lines += list(extra_lines)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def build_lake(root: Path, n_flights=3, month="2016-04") -> Path:
    """A complete tiny lake: routes.yaml, LEBL→LEMD radar flights + other traffic, METAR and analytic GFS."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "routes.yaml").write_text(default_routes_yaml())
    radar = root / "landing" / "radar" / month
    radar.mkdir(parents=True)
    rng = np.random.default_rng(0)
    tracks = [lebl_lemd_track(icao24=f"3451{i:02x}", callsign=f"IBE{100 + i}", t_start_s=T_APRIL + 3600 * (1 + 2 * i),
                              rng=rng, jitter_s=1.0) for i in range(n_flights)]
    # Other traffic: LEMD → LEBL (not the route), and an overflight.
    lebl, lemd = airport("LEBL"), airport("LEMD")
    tracks.append(linear_track("4ca001", "RYR1", T_APRIL + 7200, lemd.lon_deg, lemd.lat_deg, lebl.lon_deg, lebl.lat_deg, 3000))
    tracks.append(linear_track("4ca002", "DLH2", T_APRIL + 9000, -3.0, 41.2, 2.5, 40.1, 2500))
    pd.concat(tracks, ignore_index=True).to_parquet(radar / "states_2016-04-01.parquet", index=False)
    write_analytic_gfs(root / "landing" / "gfs" / month, hours=(0, 6, 12, 18))
    metar_iem_csv(root / "landing" / "metar" / "LEMD.csv")
    return root


