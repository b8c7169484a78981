"""The one unit table (``detube.units``): its dimensions are consistent with the relations between the units,
and parsing follows the prefixes."""
import pytest

from detube import units


def dims(u):
    e = units.si_exponents(u)
    return tuple(e.get(k, 0) for k in ("kg", "m", "s", "A"))


def combine(a, b, sign=1):
    return tuple(x + sign * y for x, y in zip(dims(a), dims(b)))


@pytest.mark.parametrize("unit,a,b,sign", [
    ("F", "C", "V", -1), ("Ohm", "V", "A", -1), ("J", "N", "m", 1), ("W", "J", "s", -1), ("C", "A", "s", 1),
    ("V", "W", "A", -1), ("V/m", "V", "m", -1), ("N/m", "N", "m", -1), ("N s/m", "N/m", "s", 1),
    ("m/N", "m", "N", -1), ("Hz", "1", "s", -1),
])
def test_dimensions_agree_with_the_relations_between_units(unit, a, b, sign):
    assert dims(unit) == combine(a, b, sign)


def test_base_units_and_prefixes():
    assert units.si_exponents("N") == {"kg": 1, "m": 1, "s": -2}
    assert units.si_exponents("1") == {}
    assert units.parse("4 kV", "V") == 4000.0 and units.parse("100 g", "kg") == pytest.approx(0.1)
    assert units.parse("20 ms", "s") == pytest.approx(0.02)
    with pytest.raises(units.UnitError, match="not a coherent SI unit"):
        units.si_exponents("g")
    with pytest.raises(units.UnitError, match="has the unit kg, expected V"):
        units.parse("4 kg", "V")
