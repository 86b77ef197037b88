"""Forecast → GeoJSON (RFC 7946), KML 2.2, CSV and a PNG map: formats QGIS, web maps and Google Earth open."""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.predict.forecast import Forecast

KML_NS = "http://www.opengis.net/kml/2.2"
GEOJSON_DECIMALS = (6, 6, 1)
"""Decimals of the GeoJSON's lon, lat (degrees) and altitude (m): 0.1 m, as RFC 7946 §11.2 advises against
more digits than the data's precision (a forecast's spread is kilometres). It halves a 40-run forecast's text
(2.2 → ~1.1 MB)."""


def _positions(xyz, arrays: bool = False):
    """Rows of [lon, lat(, alt)] rounded to ``GEOJSON_DECIMALS``: a list of lists, or with ``arrays`` the
    [n, 2 or 3] array of the same numbers."""
    a = np.asarray(xyz, dtype=float)
    if not len(a):
        return a.reshape(0, a.shape[1] if a.ndim == 2 else 0) if arrays else []
    rounded = np.column_stack([np.round(a[:, i], GEOJSON_DECIMALS[i]) for i in range(a.shape[1])])
    return rounded if arrays else rounded.tolist()


def _iso(t_s: float) -> str:
    return pd.Timestamp(t_s, unit="s", tz="UTC").strftime("%Y-%m-%dT%H:%M:%SZ")


def _properties(fc: Forecast) -> dict:
    return {
        "route": fc.route, "setting": fc.setting, "cluster": fc.cluster_key,
        "cluster_probability": fc.cluster_probability,
        "cluster_probabilities": fc.cluster_probabilities,
        "start_time": _iso(fc.start_time_s), "dt_s": fc.dt_s,
        "eta": _iso(fc.eta_s["median"]), "eta_p10": _iso(fc.eta_s["p10"]), "eta_p90": _iso(fc.eta_s["p90"]),
        "eta_spread_s": fc.eta_s["p90"] - fc.eta_s["p10"], "reached_fraction": fc.eta_s["reached_fraction"],
        "n_runs": int(fc.runs["run"].nunique()), "weather": fc.weather,
        "estimator": fc.estimator, "estimator_reason": fc.estimator_reason, "configuration": fc.configuration,
        "sampling_log_std": fc.sampling_log_std, "ensemble": fc.ensemble, "approach": fc.approach,
        "time_spread": fc.time_spread, "alt_spread": fc.alt_spread, "track_runs_weight": fc.track_runs_weight,
        "inputs": fc.inputs, "notes": list(fc.notes),
    }


def _ring(fc: Forecast) -> list[list[float]]:
    """Corridor polygon ring, counter-clockwise (RFC 7946 §3.1.6), closed."""
    s = fc.steps
    left = list(zip(s["left_lon_deg"], s["left_lat_deg"], strict=True))
    right = list(zip(s["right_lon_deg"], s["right_lat_deg"], strict=True))
    ring = _positions(right + left[::-1])
    ring.append(ring[0])
    x, y = np.array(ring).T
    if 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) < 0:  # clockwise → reverse
        ring = ring[::-1]
    return ring


def _label(fc: Forecast) -> str:
    return {"MedianTrack": "median", "MeanAction": "mean-action", "Medoid": "medoid"}.get(fc.estimator, fc.estimator)


def _run_lines(fc: Forecast, arrays: bool = False) -> tuple[list, list[bool]]:
    """Each stochastic run as [[lon, lat, alt_m], ...] from its start (with ``arrays``: its [n, 3] array), in run
    order, and whether it arrived."""
    runs = fc.runs.sort_values(["run", "step"], kind="stable")
    _, first, counts = np.unique(runs["run"].to_numpy(), return_index=True, return_counts=True)
    points = _positions(runs[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float), arrays)
    ends = np.cumsum(counts)
    lines = [points[e - n:e] for e, n in zip(ends.tolist(), counts.tolist(), strict=True)]
    reached = (runs["reached"].to_numpy(dtype=bool)[first].tolist() if "reached" in runs.columns
               else [None] * len(lines))
    return lines, reached


def to_geojson(fc: Forecast, arrays: bool = False) -> dict:
    """FeatureCollection: the forecast track (LineString, [lon, lat, alt_m]; ``estimator`` names which), 10–90 %
    corridor (Polygon), start and predicted arrival (Points), and every stochastic run (MultiLineString, one
    line per run from the start; ``reached`` per run).

    ``arrays``: the track's and the runs' coordinates as numpy arrays of the same rounded numbers, for a
    serialiser that writes arrays itself (orjson's ``OPT_SERIALIZE_NUMPY`` writes the same text as for the lists,
    without making a Python float per number)."""
    s = fc.steps
    line = _positions(s[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float), arrays)
    props = _properties(fc)
    feats = [
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": line},
         "properties": {**props, "kind": "track",
                        "times": [_iso(t) for t in s["time_s"]],
                        "alt_p10_m": s["alt_p10_m"].to_numpy(dtype=float).tolist(),
                        "alt_p90_m": s["alt_p90_m"].to_numpy(dtype=float).tolist()}},
        {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [_ring(fc)]},
         "properties": {"kind": "lateral_corridor_p10_p90", "route": fc.route}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": line[0]},
         "properties": {"kind": "start", "time": props["start_time"]}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": line[-1]},
         "properties": {"kind": "predicted_arrival", "eta": props["eta"], "eta_p10": props["eta_p10"],
                        "eta_p90": props["eta_p90"]}},
    ]
    runs, reached = _run_lines(fc, arrays)
    feats.append({"type": "Feature", "geometry": {"type": "MultiLineString", "coordinates": runs},
                  "properties": {"kind": "runs", "n_runs": len(runs), "reached": reached, "dt_s": fc.dt_s}})
    return {"type": "FeatureCollection", "features": feats}


def to_kml(fc: Forecast) -> str:
    """KML 2.2 document: the forecast track at absolute altitude, corridor polygon, start and arrival pins."""
    ET.register_namespace("", KML_NS)
    k = f"{{{KML_NS}}}"
    root = ET.Element(k + "kml")
    doc = ET.SubElement(root, k + "Document")
    ET.SubElement(doc, k + "name").text = f"{fc.route} prediction ({fc.setting})"
    props = _properties(fc)
    ET.SubElement(doc, k + "description").text = (
        f"cluster {fc.cluster_key} (p={fc.cluster_probability}); ETA {props['eta']} "
        f"[{props['eta_p10']} – {props['eta_p90']}], {props['n_runs']} runs")
    s = fc.steps

    def placemark(name: str) -> ET.Element:
        pm = ET.SubElement(doc, k + "Placemark")
        ET.SubElement(pm, k + "name").text = name
        return pm

    track = ET.SubElement(placemark(f"{_label(fc)} track"), k + "LineString")
    ET.SubElement(track, k + "altitudeMode").text = "absolute"
    ET.SubElement(track, k + "coordinates").text = " ".join(
        f"{a:.6f},{b:.6f},{c:.1f}" for a, b, c in zip(s["lon_deg"], s["lat_deg"], s["alt_m"], strict=True))
    poly = ET.SubElement(placemark("10–90 % lateral corridor"), k + "Polygon")
    ring = ET.SubElement(ET.SubElement(ET.SubElement(poly, k + "outerBoundaryIs"), k + "LinearRing"), k + "coordinates")
    ring.text = " ".join(f"{x:.6f},{y:.6f}" for x, y in _ring(fc))
    for name, row in (("start " + props["start_time"], s.iloc[0]), ("arrival " + props["eta"], s.iloc[-1])):
        pt = ET.SubElement(placemark(name), k + "Point")
        ET.SubElement(pt, k + "coordinates").text = f"{row['lon_deg']:.6f},{row['lat_deg']:.6f},{row['alt_m']:.1f}"
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode")


def to_csv(fc: Forecast) -> str:
    """Per-step table with UTC times, the cluster and the ETA spread as constant columns."""
    s = fc.steps.copy()
    s.insert(1, "time_utc", [_iso(t) for t in s["time_s"]])
    s["cluster"] = fc.cluster_key
    s["cluster_probability"] = fc.cluster_probability
    s["eta_utc"] = _iso(fc.eta_s["median"])
    s["eta_p10_utc"] = _iso(fc.eta_s["p10"])
    s["eta_p90_utc"] = _iso(fc.eta_s["p90"])
    return s.to_csv(index=False, float_format="%.6f")


def plot_png(fc: Forecast, bbox=None, destination=None) -> bytes:
    """Map of every run, the forecast track and its corridor, and the altitude band over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = fc.steps
    fig, (ax, az) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.4, 1]})
    for _, r in fc.runs.groupby("run"):
        ax.plot(r["lon_deg"], r["lat_deg"], color="tab:blue", lw=0.4, alpha=0.35)
    ring = np.array(_ring(fc))
    ax.fill(ring[:, 0], ring[:, 1], color="tab:orange", alpha=0.25, label="10–90 % corridor")
    ax.plot(s["lon_deg"], s["lat_deg"], color="tab:orange", lw=1.8, label=f"{_label(fc)} track")
    ax.plot(s["lon_deg"].iloc[0], s["lat_deg"].iloc[0], "k^", label="start")
    if destination is not None:
        ax.plot(destination.lon_deg, destination.lat_deg, "r*", ms=10, label=destination.icao)
    if bbox is not None:
        ax.plot([bbox.lon_min, bbox.lon_max, bbox.lon_max, bbox.lon_min, bbox.lon_min],
                [bbox.lat_min, bbox.lat_min, bbox.lat_max, bbox.lat_max, bbox.lat_min], "r--", lw=0.7)
    ax.set_xlabel("longitude (°)")
    ax.set_ylabel("latitude (°)")
    ax.legend(fontsize=7)
    minutes = (s["time_s"] - fc.start_time_s) / 60.0
    az.fill_between(minutes, s["alt_p10_m"], s["alt_p90_m"], color="tab:orange", alpha=0.3, label="10–90 % altitude")
    az.plot(minutes, s["alt_m"], color="tab:orange", lw=1.5, label=_label(fc))
    az.set_xlabel("minutes after start")
    az.set_ylabel("altitude (m)")
    az.legend(fontsize=7)
    prob = "" if fc.cluster_probability is None else f" (p = {fc.cluster_probability:.2f})"
    fig.suptitle(f"{fc.route} {fc.setting}: cluster {fc.cluster_key}{prob}; track: {_label(fc)}; "
                 f"ETA {_iso(fc.eta_s['median'])} [{_iso(fc.eta_s['p10'])[11:]} – {_iso(fc.eta_s['p90'])[11:]}]",
                 fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def write_outputs(fc: Forecast, out_prefix: str | Path, formats=("geojson", "kml", "csv"), plot: bool = False,
                  bbox=None, destination=None) -> dict[str, Path]:
    """Write ``<prefix>.geojson/.kml/.csv`` (and ``.png``); return the paths written."""
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    makers = {"geojson": lambda: json.dumps(to_geojson(fc), indent=1), "kml": lambda: to_kml(fc), "csv": lambda: to_csv(fc)}
    for f in formats:
        if f not in makers:
            raise ValueError(f"unknown output format {f!r}; choose from {sorted(makers)}")
        path = prefix.with_name(prefix.name + "." + f)
        path.write_text(makers[f]())
        written[f] = path
    if plot:
        path = prefix.with_name(prefix.name + ".png")
        path.write_bytes(plot_png(fc, bbox, destination))
        written["png"] = path
    return written
