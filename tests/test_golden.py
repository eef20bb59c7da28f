"""Golden values: the README's open-loop, PWM and ST rows of ``compare`` on paper-table3.

These rows involve no solver and no wall clock, so they are exact functions of the model; a
change of the plant, the metrics or the two-stage controller that moves them must be a
deliberate one (update the README with it).
"""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping import compare, load_scenario


@pytest.fixture(scope="module")
def rows():
    result = compare(load_scenario("paper-table3"), only=["PWM", "ST"])
    return {m.controller: m for m in result.metrics}


@pytest.mark.parametrize(
    ("name", "N_s", "T_d", "gas_s", "improvement"),
    [
        ("open-loop", 0, (4.150, 1.511, 0.862), 0.0, None),
        ("PWM", 5199, (0.800, 0.581, 0.596), 20.000, (35.5, 15.7, -14.6)),
        ("ST", 3786, (1.741, 0.641, 0.367), 20.660, (29.7, 17.0, -4.7)),
    ],
)
def test_readme_rows(rows, name, N_s, T_d, gas_s, improvement):
    m = rows[name]
    assert m.N_s == N_s
    np.testing.assert_allclose(m.T_d, T_d, atol=5e-4)
    assert m.gas_s == pytest.approx(gas_s, abs=5e-4)
    if improvement is None:
        assert m.improvement is None
    else:
        np.testing.assert_allclose(m.improvement, improvement, atol=0.05)


def test_readme_cost_rows(rows):
    assert rows["open-loop"].cost == pytest.approx(655989.3, abs=0.05)
    assert rows["PWM"].cost == pytest.approx(475499.0, abs=0.05)
    assert rows["ST"].cost == pytest.approx(462599.0, abs=0.05)
