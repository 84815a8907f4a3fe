"""The declarative parameter checks (tsc.params): every message names the parameter, what it
must be and what it got; numbers are read as the fit reads them."""

from __future__ import annotations

import math

import pytest

from tsc.dpgmm import DPGMM
from tsc.estimator import TransitionStateClustering
from tsc.params import Interval, Options, check_params

TABLE = {
    "rho": [Interval("real", 0, 1, closed="right")],
    "window": [Interval("integer", 1, None)],
    "n_max": [Interval("count", 1, None)],
    "tol": [Interval("real", 0, None), None],
    "delta": [Interval("real", 0, None, note="or inf")],
    "dtype": [Options(("float32", "float64"))],
}
GOOD = {"rho": 0.5, "window": 1, "n_max": 3, "tol": None, "delta": 0.1, "dtype": "float32"}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"rho": 0}, "rho must be in (0, 1], got 0"),
        ({"rho": math.nan}, "rho must be in (0, 1], got nan"),
        ({"window": 1.0}, "window must be an integer >= 1, got 1.0"),
        ({"n_max": 0}, "n_max must be >= 1, got 0"),
        ({"n_max": "many"}, "n_max must be a number >= 1, got 'many'"),
        ({"tol": -1}, "tol must be >= 0 or None, got -1"),
        ({"delta": "x"}, "delta must be a number >= 0 (or inf), got 'x'"),
        ({"dtype": "float16"}, "dtype must be 'float32' or 'float64', got 'float16'"),
        ({"rho": 2, "n_max": 0}, "rho must be"),  # the first wrong one in the table's order
    ],
)
def test_a_wrong_value_is_named_with_what_it_must_be(change, message):
    with pytest.raises(ValueError) as err:
        check_params({**GOOD, **change}, TABLE)
    assert str(err.value).startswith(message)


def test_edge_values_pass_those_just_beyond_fail_and_counts_are_read_as_the_fit_reads_them():
    edges = {**GOOD, "n_max": 20.0, "delta": math.inf, "tol": 0, "rho": 1}
    assert check_params(edges, TABLE) is None  # a count given as 20.0, inf, both closed ends
    rho, = TABLE["rho"]
    n_max, = TABLE["n_max"]
    window, = TABLE["window"]
    assert rho.accepts(1) and not rho.accepts(1.0000001) and not rho.accepts(0)
    # a count is read as the fit reads it, int(value): 1.9 is 1, 0.9 is 0
    assert n_max.accepts(20.0) and n_max.accepts(1.9) and not n_max.accepts(0.9)
    assert window.accepts(3) and not window.accepts(3.0)  # an integer: not a float


def test_every_checked_parameter_is_a_parameter_of_its_estimator():
    for cls in (TransitionStateClustering, DPGMM):
        assert set(cls._parameter_table) <= set(cls().get_params())
