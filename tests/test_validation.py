"""The shared integer validator: accepts Python and NumPy integers in range, rejects everything else
with the caller's error class and a message naming the value and the range."""

from __future__ import annotations

import numpy as np
import pytest

from shoulder_opt._validation import as_integer
from shoulder_opt.errors import ControlError, InputError, ShoulderOptError


@pytest.mark.parametrize("value", [0, 3, np.int64(2), np.int32(1)])
def test_integers_in_range_are_returned_as_int(value):
    out = as_integer(value, "leg", 0, 3)
    assert out == int(value) and type(out) is int


@pytest.mark.parametrize("value", [True, np.bool_(False), 1.0, "2", None, -1, 4, np.float64(2.0), 2 + 0j])
def test_anything_else_is_rejected_with_the_range(value):
    with pytest.raises(InputError, match=r"leg must be an integer in 0\.\.3 \(0-based\), got"):
        as_integer(value, "leg", 0, 3, what="(0-based)")


def test_open_ranges_name_their_bound_and_use_the_callers_error():
    with pytest.raises(ControlError, match="n must be a non-negative integer, got -1"):
        as_integer(-1, "n", 0, error=ControlError)
    with pytest.raises(ControlError, match="horizon must be a positive integer"):
        as_integer(0, "horizon", 1, error=ControlError)
    with pytest.raises(InputError, match=r"window must be an integer >= 10 \[samples\], got 9"):
        as_integer(9, "window", 10, what="[samples]")
    assert issubclass(InputError, ShoulderOptError) and as_integer(10**12, "big", 1) == 10**12
