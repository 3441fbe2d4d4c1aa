"""``convert.all_finite`` / ``all_plausible``: the fast path for scalars, tuples and small arrays
says exactly what numpy says, for every kind of value a node checks."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_ros import convert

SPECIAL = [0.0, -0.0, 1.0, -2.5, 3, convert.MAX_INPUT, -convert.MAX_INPUT,
           np.nextafter(convert.MAX_INPUT, np.inf), 1e300, float("nan"), float("inf"),
           -float("inf")]
numbers = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True),
                    st.integers(-10**7, 10**7))
values = st.one_of(
    numbers,
    st.lists(numbers, max_size=20).map(lambda xs: np.array(xs, dtype=float)),  # small and big
    st.tuples(numbers, numbers, numbers),
    numbers.map(np.float64),
    st.lists(numbers, min_size=4, max_size=4).map(lambda xs: np.array(xs).reshape(2, 2)),
    st.booleans(),
)


def numpy_plausible(*vs: object) -> bool:
    return all(bool(np.all(np.abs(np.asarray(v, dtype=float)) <= convert.MAX_INPUT)) for v in vs)


def numpy_finite(*vs: object) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(v, dtype=float)))) for v in vs)


@settings(max_examples=600, deadline=None)
@given(st.lists(values, min_size=1, max_size=4))
def test_checks_agree_with_numpy(args: list[object]) -> None:
    assert convert.all_plausible(*args) == numpy_plausible(*args)
    assert convert.all_finite(*args) == numpy_finite(*args)


def test_the_edges() -> None:
    assert convert.all_plausible(1.0, (2.0, -convert.MAX_INPUT), np.zeros(3))
    assert not convert.all_plausible(1.0, np.array([0.0, np.nan]))
    assert not convert.all_plausible((0.0, 1e300, 0.0))
    assert not convert.all_finite(np.full(100, np.inf))  # a big array goes through numpy
    assert convert.all_finite(1e300, np.ones(100))
