"""The destination's forecast weather for the classifier (paper §4.2, §5.1): the five METAR features.

Accepted forms: a METAR/TAF-like report string (``"LEMD 121200Z 36012G25KT 9999 Q1015"``; a TAF's
first/base-conditions group is read the same way after its header) or the five numbers
``wind_dir_deg, wind_speed_kt, altimeter_inhg, visibility_mi, gust_kt``. Conventions are the ingest's
(docs/architecture.md): VRB → direction 0°, no gust group → gust 0 kt, CAVOK/9999 → 6.21 mi.
"""

from __future__ import annotations

import re

import numpy as np

from pipeline.features import METAR_FEATURES
from pipeline.ingest.metar_reports import parse_report

_TAF_HEADER = re.compile(r"^(TAF\s+)?(AMD\s+|COR\s+)?([A-Z]{4})\s+(\d{6}Z)\s+(\d{4}/\d{4})\s+")


class WeatherInputError(ValueError):
    """Weather that cannot be turned into the five features; the message quotes the input."""


def features_from_values(values) -> dict[str, float]:
    """Five numbers (in METAR_FEATURES order) or a mapping with those keys (``metar_`` prefix optional)."""
    if isinstance(values, dict):
        out = {}
        for name in METAR_FEATURES:
            short = name.removeprefix("metar_")
            if name in values:
                out[name] = values[name]
            elif short in values:
                out[name] = values[short]
            else:
                raise WeatherInputError(f"weather features {sorted(values)}: missing {name!r}")
        vals = [out[n] for n in METAR_FEATURES]
    else:
        vals = list(values)
        if len(vals) != len(METAR_FEATURES):
            raise WeatherInputError(f"weather features {vals!r}: expected {len(METAR_FEATURES)} numbers {METAR_FEATURES}")
    try:
        arr = np.asarray(vals, dtype=float)
    except (TypeError, ValueError):
        raise WeatherInputError(f"weather features {vals!r}: not numbers") from None
    if not np.isfinite(arr).all():
        raise WeatherInputError(f"weather features {vals!r}: NaN or infinite values")
    wind_dir, speed, alt_inhg, vis, gust = arr
    if not (0 <= wind_dir <= 360 and speed >= 0 and gust >= 0 and vis >= 0 and 25.0 <= alt_inhg <= 33.0):
        raise WeatherInputError(
            f"weather features {vals!r}: out of range (direction 0–360°, speeds ≥ 0 kt, altimeter 25–33 inHg, visibility ≥ 0 mi)")
    return dict(zip(METAR_FEATURES, (float(v) for v in arr), strict=True))


def features_from_report(text: str, valid_time_s: float) -> dict[str, float]:
    """Parse a METAR (or the base group of a TAF) into the five features; ``valid_time_s`` gives month/year."""
    raw = " ".join(str(text).split())
    m = _TAF_HEADER.match(raw)
    if m:  # TAF: "TAF LEMD 121100Z 1212/1318 36012KT 9999 ..." → a METAR-like base group
        body = raw[m.end():].split(" BECMG")[0].split(" TEMPO")[0].split(" FM")[0].split(" PROB")[0]
        raw = f"{m.group(3)} {m.group(4)} {body}"
    feats, mode = parse_report(raw, valid_time_s)
    if feats is None:
        raise WeatherInputError(f"cannot parse weather report {text!r}: {mode}")
    speed = feats["wind_speed_kt"]
    if not np.isfinite(speed):
        raise WeatherInputError(f"weather report {text!r}: no wind group")
    direction = 0.0 if feats["wind_is_vrb"] or not np.isfinite(feats["wind_dir_deg"]) else feats["wind_dir_deg"]
    gust = feats["gust_kt"] if np.isfinite(feats["gust_kt"]) else 0.0
    altimeter = feats["altimeter_inhg"]
    if not np.isfinite(altimeter):
        raise WeatherInputError(f"weather report {text!r}: no altimeter group (Q#### or A####), needed by the classifier")
    vis = feats["visibility_mi"]
    if not np.isfinite(vis):
        vis = 6.21 if re.search(r"\bCAVOK\b", raw) else np.nan
    if not np.isfinite(vis):
        raise WeatherInputError(f"weather report {text!r}: no visibility group")
    return features_from_values([direction, speed, altimeter, vis, gust])
