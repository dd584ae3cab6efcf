"""Tests for latentwrap.validation: the integer and float checks every constructor shares."""

from __future__ import annotations

import math

import numpy as np
import pytest

from latentwrap.validation import check_float, check_int


@pytest.mark.parametrize("value", [3, np.int64(3), np.uint8(3)])
def test_check_int_returns_a_plain_int(value: object) -> None:
    got = check_int("n", value, minimum=1)
    assert got == 3 and type(got) is int


def test_check_int_accepts_the_minimum_itself() -> None:
    assert check_int("seed", 0, minimum=0) == 0
    assert check_int("k", 1, minimum=1) == 1


@pytest.mark.parametrize("value", [2.0, "2", None, True, np.bool_(True), [2]])
def test_check_int_refuses_non_integers_and_bools(value: object) -> None:
    with pytest.raises(TypeError, match=r"^n must be an int, got \w+ "):
        check_int("n", value, minimum=1)


def test_check_int_refuses_values_below_the_minimum() -> None:
    with pytest.raises(ValueError, match=r"^horizon must be >= 1, got 0$"):
        check_int("horizon", 0, minimum=1)
    with pytest.raises(ValueError, match=r"^seed must be >= 0, got -1$"):
        check_int("seed", -1)


def test_check_int_states_expected_in_both_messages() -> None:
    with pytest.raises(TypeError, match=r"^size must be an int >= 1, got float 32\.0$"):
        check_int("size", 32.0, minimum=1, expected="an int >= 1")
    with pytest.raises(ValueError, match=r"^size must be an int >= 1, got 0$"):
        check_int("size", 0, minimum=1, expected="an int >= 1")


def test_check_float_returns_a_plain_float() -> None:
    for value in (1, 0.25, np.float32(0.25), np.int8(1)):
        got = check_float("gamma", value)
        assert got == float(value) and type(got) is float


@pytest.mark.parametrize("value", ["0.5", None, True, [0.5]])
def test_check_float_refuses_non_numbers(value: object) -> None:
    with pytest.raises(TypeError, match=r"^temperature must be a number, got "):
        check_float("temperature", value)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, np.float32("nan")])
def test_check_float_refuses_non_finite_numbers(value: object) -> None:
    with pytest.raises(ValueError, match=r"^temperature must be finite, got "):
        check_float("temperature", value)
