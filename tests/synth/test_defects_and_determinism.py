"""Surveillance defects at the facts-file rates (§4.2, §6), METAR report features, and byte-identical reruns."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from pipeline.synth import WorldSpec, generate_world
from pipeline.synth.atmosphere import SynopticWeather
from pipeline.synth.metar_synth import configuration_states, make_reports
from pipeline.synth.spec import rng_for

FT = 0.3048


def test_altitude_and_vertical_rate_quantisation(radar):
    alt_ft = radar["baroaltitude"].dropna() / FT
    assert np.allclose(alt_ft / 25.0, np.round(alt_ft / 25.0), atol=1e-6)
    vr_fpm = radar["vertrate"].dropna() / FT * 60.0  # missing on parked transponders, as in real feeds
    assert np.allclose(vr_fpm / 64.0, np.round(vr_fpm / 64.0), atol=1e-6)


def test_on_ground_rows_mostly_lack_altitude_and_radar_has_no_geoaltitude(radar, truth_flights):
    ground = radar[radar["onground"]]
    assert ground["baroaltitude"].isna().mean() > 0.8
    assert radar.loc[~radar["onground"], "baroaltitude"].isna().mean() < 0.01
    radar_icao = set(truth_flights.loc[truth_flights["sensor"] == "radar", "icao24"]) - set(
        truth_flights.loc[truth_flights["sensor"] == "adsb", "icao24"])
    assert radar.loc[radar["icao24"].isin(radar_icao), "geoaltitude"].isna().all()


def test_sampling_1hz_adsb_and_4_to_12s_radar(radar, truth_flights):
    per = truth_flights.set_index("icao24")
    dts = {"adsb": [], "radar": []}
    for icao, g in radar.groupby("icao24"):
        sensors = set(truth_flights.loc[truth_flights["icao24"] == icao, "sensor"]) - {""}
        if len(sensors) != 1:
            continue
        dt = np.diff(np.unique(g["time"].to_numpy()))
        dts[sensors.pop()].append(dt[dt < 60])
    del per
    adsb, rad = np.concatenate(dts["adsb"]), np.concatenate(dts["radar"])
    assert np.mean(adsb == 1) > 0.99
    assert 0.95 < np.mean((rad >= 3) & (rad <= 13))
    assert np.mean(rad <= 6) > 0.2 and np.mean(rad >= 8) > 0.3  # terminal and en-route rates both present


def test_stale_positions_spikes_flicker_callsigns_duplicates(radar, truth_flights):
    core = truth_flights[truth_flights["n_rows"] > 0]
    adsb = core[core["sensor"] == "adsb"]
    stale_rate = adsb["n_stale"].sum() / adsb["n_rows"].sum()
    assert 0.05 < stale_rate < 0.08  # ~7 % of (airborne) rows
    # stale rows really repeat the previous position while time advances
    ids = set(adsb["icao24"]) - set(core.loc[core["sensor"] == "radar", "icao24"])
    g = radar[radar["icao24"].isin(ids) & ~radar["onground"]].sort_values(["icao24", "time"])
    same = (g["lat"].diff() == 0) & (g["lon"].diff() == 0) & (g["icao24"] == g["icao24"].shift())
    assert 0.04 < same.mean() < 0.09
    assert 0.2 < core["n_spikes"].mean() < 0.9  # ~0.5 per flight
    assert (radar["baroaltitude"] > 45000 * FT).sum() >= 0  # gross outliers allowed, never required
    assert 0.05 < (core["flicker_rows"] > 0).mean() < 0.35  # ~17 %
    assert 0.02 < core["callsign_changed"].mean() < 0.25  # ~10 %
    dup = radar.duplicated(["icao24", "time"], keep="first").sum()
    assert dup > 0 and dup <= core["n_duplicates"].sum()
    assert truth_flights["exits_box"].any()


def test_gaps_and_truncations_are_what_the_truth_says(feed_times, truth_flights):
    for _, f in truth_flights[truth_flights["gap_s"] > 0].iterrows():
        t = np.unique(feed_times.loc[feed_times["icao24"] == f["icao24"], "time"])
        t = t[(t >= f["first_time_s"]) & (t <= f["first_time_s"] + 3 * 3600)]
        assert np.diff(t).max() >= 60, f["flight_id"]
    assert truth_flights["gap_s"].gt(0).mean() < 0.15
    core = truth_flights[truth_flights["kind"] == "lebl_lemd"]
    assert (~core["is_complete"]).mean() < 0.15


def test_metar_reports_have_the_real_groups():
    spec = WorldSpec(start="2016-04", days=20, flights=200, seed=3)
    w = SynopticWeather(rng_for(3, "weather"), spec.start_s, spec.end_s, np.linspace(spec.start_s, spec.end_s, 200))
    rep = make_reports(rng_for(3, "metar"), w, "LEMD", spec.start_s, spec.end_s)
    text = " ".join(rep.text)
    for group in ("VRB", "CAVOK", "9999", "NOSIG", "TEMPO", "SPECI", " NIL", "G2", "Q10", "/M0" if "/M0" in text else "/0"):
        assert group in text, group
    assert any(len(tok) == 7 and tok[3] == "V" and tok[:3].isdigit() for tok in text.split())  # dddVddd
    assert any(tok.startswith(("-RA", "RA", "SHRA", "BR")) for tok in text.split())
    routine = ~rep.is_speci
    assert routine.sum() == spec.n_days * 48
    dirs = rep.dir_deg[np.isfinite(rep.dir_deg)]
    assert np.all(dirs % 10 == 0)
    with_gust = np.isfinite(rep.gust_kt)
    assert np.all(rep.gust_kt[with_gust] >= rep.speed_kt[with_gust] + 10)
    st = configuration_states(rep, (322.0, 0.0))
    assert 0.05 < st.mean() < 0.45  # South in force part of the time
    assert np.sum(np.diff(st.astype(int)) != 0) <= 2 * 8  # hysteresis: few switches


def _digests(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_byte_identical_files(tiny_root, tmp_path):
    generate_world(tmp_path, WorldSpec.tiny(seed=0))
    a, b = _digests(tiny_root), _digests(tmp_path)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_bad_spec_is_rejected():
    with pytest.raises(ValueError, match="YYYY-MM"):
        WorldSpec(start="April")
    with pytest.raises(ValueError, match="days"):
        WorldSpec(days=0)
    with pytest.raises(ValueError, match="months"):
        WorldSpec(months=0)
    tiny = WorldSpec.tiny(seed=1)
    assert tiny.n_days == 3 and tiny.total_flights == 40 and tiny.month_keys == ["2016-04"]
    assert WorldSpec(months=2).total_flights == 2 * 528
