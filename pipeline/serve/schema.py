"""The ``POST /forecast`` request body, validated field by field (docs/serve.md)."""

from __future__ import annotations

import math
from typing import Literal

import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, field_validator

from pipeline.features import METAR_FEATURES
from pipeline.predict.api import StartState
from pipeline.predict.estimators import ESTIMATORS
from pipeline.predict.settings import MULT_POLICIES, ONE_POLICY

MAX_RUNS = 200
MAX_ALT_M = 20_000.0
MAX_ELAPSED_S = 86_400.0
FEATURE_NAMES = tuple(n.removeprefix("metar_") for n in METAR_FEATURES)
"""The keys of ``features``: the five destination METAR features (``metar_`` prefix optional)."""


class ForecastRequest(BaseModel):
    """One flight to forecast: tactical (``lon_deg``, ``lat_deg``, ``alt_m`` all given, ``time`` the current state's)
    or pre-tactical (none of them, ``time`` the take-off)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    route: str = Field(min_length=1, max_length=200, description="a route name of the lake's routes.yaml")
    time: str = Field(max_length=64, description="ISO 8601, UTC where no zone is given")
    lon_deg: float | None = Field(None, ge=-180.0, le=180.0)
    lat_deg: float | None = Field(None, ge=-90.0, le=90.0)
    alt_m: float | None = Field(None, ge=-500.0, le=MAX_ALT_M)
    elapsed_s: float | None = Field(None, ge=0.0, le=MAX_ELAPSED_S, description="seconds since take-off")
    metar: str | None = Field(None, min_length=1, max_length=2000,
                              description="the destination's forecast METAR (or a TAF's base group)")
    features: dict[str, float] | None = Field(None, description=f"the five METAR features {FEATURE_NAMES}")
    setting: Literal[MULT_POLICIES, ONE_POLICY] = MULT_POLICIES  # type: ignore[valid-type]
    runs: int = Field(20, ge=1, le=MAX_RUNS)
    seed: int = Field(0, ge=0, le=2**63 - 1)
    estimator: Literal[ESTIMATORS] | None = None  # type: ignore[valid-type]

    @field_validator("time")
    @classmethod
    def _iso_time(cls, v: str) -> str:
        time_s(v)
        return v

    @field_validator("features")
    @classmethod
    def _feature_keys(cls, v: dict[str, float] | None) -> dict[str, float] | None:
        if v is None:
            return v
        keys = {k.removeprefix("metar_") for k in v}
        if keys != set(FEATURE_NAMES) or len(keys) != len(v):
            raise ValueError(f"needs exactly the keys {list(FEATURE_NAMES)}, got {sorted(v)}")
        if not all(math.isfinite(x) for x in v.values()):
            raise ValueError("values must be finite numbers")
        return v

    def cross_field_error(self) -> tuple[str, str] | None:
        """(the field, what is wrong) where fields that are each valid do not go together; None where they do."""
        position = ("lon_deg", "lat_deg", "alt_m")
        given = [n for n in position if getattr(self, n) is not None]
        if given and len(given) != 3:
            missing = [n for n in position if n not in given]
            return missing[0], (f"a tactical start needs lon_deg, lat_deg and alt_m: {', '.join(missing)} missing "
                                "(or leave out all three for a pre-tactical start)")
        if self.metar is not None and self.features is not None:
            return "metar", "give metar or features, not both"
        return None

    def start(self) -> StartState:
        t = time_s(self.time)
        if self.lon_deg is None:
            return StartState(t, elapsed_s=self.elapsed_s)
        return StartState(t, self.lon_deg, self.lat_deg, self.alt_m, self.elapsed_s)

    def weather(self):
        """The weather argument of ``forecast_flight``: the METAR text, the features, or None."""
        return self.metar if self.metar is not None else self.features


def time_s(text: str) -> float:
    """Epoch seconds of an ISO 8601 time (UTC where no zone is given); ValueError naming the text."""
    try:
        ts = pd.Timestamp(text)
    except (ValueError, TypeError, OverflowError):
        ts = None
    if ts is None or ts is pd.NaT or pd.isna(ts):
        raise ValueError(f"cannot read time {text!r} (use ISO 8601, e.g. 2016-04-12T10:20:00Z)")
    ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
    return ts.value / 1e9
