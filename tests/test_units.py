"""Speed units as loggers and cycle files write them (:func:`equicycle.units.parse_speed_unit`)."""

from __future__ import annotations

import pytest

from equicycle.errors import UnitError
from equicycle.units import KMH, MPH, parse_speed_unit
from tasks.cycles import speed_factor


@pytest.mark.parametrize("text, factor", [
    ("km/h", KMH), ("kmh", KMH), ("kph", KMH), ("KPH", KMH), ("kmph", KMH), ("[km/h]", KMH), ("(km/h)", KMH),
    ("km h-1", KMH), ("km.h-1", KMH), ("km·h⁻¹", KMH), ("km h^-1", KMH), ("km/hr", KMH), ("km per hour", KMH),
    (" Km/H ", KMH), ("kmh-1", KMH),
    ("m/s", 1.0), ("mps", 1.0), ("m s-1", 1.0), ("[m/s]", 1.0), ("m*s**-1", 1.0), ("m/sec", 1.0), ("m.s-1", 1.0),
    ("mph", MPH), ("MPH", MPH), ("mi/h", MPH), ("[mph]", MPH), ("miles per hour", MPH),
])
def test_the_spellings_loggers_write_are_read_as_speeds(text, factor):
    assert parse_speed_unit(text) == pytest.approx(factor, rel=1e-12)
    assert speed_factor(text) == pytest.approx(factor, rel=1e-12)


@pytest.mark.parametrize("text", ["", "rpm", "%", "m", "km", "km/h/s", "m s-2", "m/s2", "[]", "N m", "h", "deg"])
def test_what_is_not_a_speed_is_not_read_as_one(text):
    assert parse_speed_unit(text) is None
    with pytest.raises(UnitError, match="unknown speed unit"):
        speed_factor(text)
