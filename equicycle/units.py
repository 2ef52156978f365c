"""The one home of unit conversions: SI inside, km/h and mph only at the edges.

``KMH`` and ``MPH`` are one km/h and one mph **in m/s** (multiply a km/h value by ``KMH`` to get
m/s); ``KMH_PER_MPS`` turns m/s into km/h for display. The tables map the unit spellings that
profiles, cycle files and DBC signals use to the factor onto the SI unit of the column.
"""

from __future__ import annotations

#: 1 km/h in m/s
KMH = 1.0 / 3.6
#: 1 mph in m/s (exact, international mile)
MPH = 0.44704
#: m/s → km/h
KMH_PER_MPS = 3.6

#: speed unit spelling → factor to m/s
SPEED_UNITS: dict[str, float] = {"mps": 1.0, "m/s": 1.0, "kmh": KMH, "km/h": KMH, "kph": KMH, "mph": MPH}
#: time unit spelling → factor to s
TIME_UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "min": 60.0, "h": 3600.0}
#: extra channels of a log and the unit spellings accepted for each → factor to the channel's SI unit
CHANNEL_UNITS: dict[str, dict[str, float]] = {
    "elevation_m": {"m": 1.0, "km": 1000.0, "ft": 0.3048},
    "grade": {"1": 1.0, "": 1.0, "%": 0.01},
    "lat_deg": {"deg": 1.0, "°": 1.0, "degree": 1.0, "degrees": 1.0},
    "lon_deg": {"deg": 1.0, "°": 1.0, "degree": 1.0, "degrees": 1.0},
    "fuel_rate_gps": {"g/s": 1.0, "gps": 1.0, "kg/s": 1000.0, "kg/h": 1.0 / 3.6, "g/h": 1.0 / 3600.0, "mg/s": 1e-3},
}


#: lengths and times that a speed unit is written with → factor to m and to s
_LENGTHS = {"m": 1.0, "meter": 1.0, "metre": 1.0, "meters": 1.0, "metres": 1.0, "km": 1000.0, "kilometer": 1000.0,
            "kilometre": 1000.0, "kilometers": 1000.0, "kilometres": 1000.0, "mi": 1609.344, "mile": 1609.344,
            "miles": 1609.344}
_TIMES = {"s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0, "h": 3600.0, "hr": 3600.0, "hour": 3600.0,
          "hours": 3600.0, "min": 60.0, "minute": 60.0}
_PER = str.maketrans({"·": " ", "*": " ", "⋅": " ", "⁻": "-", "¹": "1", "_": " "})


def parse_speed_unit(text: str | None) -> float | None:
    """The factor to m/s of a speed unit as loggers write it, or None when ``text`` is not a speed.

    Accepted: the spellings of :data:`SPEED_UNITS` (``km/h``, ``kmh``, ``kph``, ``mph``, ``m/s``, ``mps``),
    in any case and inside brackets (``[km/h]``, ``(mph)``); a quotient ``LENGTH/TIME`` (``km/hr``,
    ``mi/h``, ``m/sec``); a product with a negative power (``km h-1``, ``km.h-1``, ``km·h⁻¹``,
    ``m s^-1``, ``m*s**-1``); ``kmph``, ``km per hour``, ``miles per hour``. LENGTH is m, km or mi
    (mile), TIME s, min or h (hr, hour) [their factors to m and s].
    """
    if text is None:
        return None
    u = str(text).strip().lower().replace("**", "^").translate(_PER)
    while len(u) > 1 and u[0] + u[-1] in ("[]", "()", "{}"):  # "[km/h]"
        u = u[1:-1].strip()
    u = " ".join(u.replace("^", "").split())
    if u in SPEED_UNITS:
        return SPEED_UNITS[u]
    if u == "kmph":
        return KMH
    num = den = None
    if " per " in u or "/" in u:
        num, _, den = (x.strip() for x in (u.partition(" per ") if " per " in u else u.partition("/")))
    else:
        parts = u.replace(".", " ").split()
        if len(parts) == 2 and parts[1].endswith("-1"):
            num, den = parts[0], parts[1][:-2]
        elif len(parts) == 1 and parts[0].endswith("-1") and len(parts[0]) > 2:  # "kmh-1"
            for ln in sorted(_LENGTHS, key=len, reverse=True):
                if parts[0].startswith(ln) and parts[0][len(ln):-2] in _TIMES:
                    num, den = ln, parts[0][len(ln):-2]
                    break
    if num in _LENGTHS and den in _TIMES:
        return _LENGTHS[num] / _TIMES[den]
    return None


def to_kmh(v_mps):
    """m/s → km/h (display only)."""
    return v_mps * KMH_PER_MPS


__all__ = ["CHANNEL_UNITS", "KMH", "KMH_PER_MPS", "MPH", "SPEED_UNITS", "TIME_UNITS", "parse_speed_unit", "to_kmh"]
