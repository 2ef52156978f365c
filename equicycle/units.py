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


def to_kmh(v_mps):
    """m/s → km/h (display only)."""
    return v_mps * KMH_PER_MPS


__all__ = ["CHANNEL_UNITS", "KMH", "KMH_PER_MPS", "MPH", "SPEED_UNITS", "TIME_UNITS", "to_kmh"]
