"""Labels: normalised as the spec says, refused when they could do harm."""

import pytest

from fastvg.errors import InvalidLabelError
from fastvg.memory.labels import normalise_label, spoken_label


@pytest.mark.parametrize(
    "raw,stored",
    [
        ("desk lamp", "desk_lamp"),
        ("Desk  Lamp", "desk_lamp"),
        ("  apple ", "apple"),
        ("rubber_duck", "rubber_duck"),
        ("café", "café"),
        ("杯子", "杯子"),
        ("🍎", "🍎"),
        ("كوب", "كوب"),
    ],
)
def test_normalise(raw, stored):
    assert normalise_label(raw) == stored


@pytest.mark.parametrize(
    "bad", ["", "   ", "../x", "a/b", "a\\b", "x" * 10_000, "ab\x00c", "tab\x1bx", "rtl\u202eoverride", "..", ".hidden"]
)
def test_refused(bad):
    with pytest.raises(InvalidLabelError):
        normalise_label(bad)


def test_spoken():
    assert spoken_label("desk_lamp") == "desk lamp"
