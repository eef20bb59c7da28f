"""The compiled kernels also run as plain Python (``NUMBA_DISABLE_JIT=1``), with the same results.

The check runs in a subprocess (numba reads the variable at import): a short closed loop of
the plant and a small binary QP solved by ``bnb``, compared with the compiled run here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

SCRIPT = r"""
import json, numpy as np
from cdpr_damping import load_robot, simulate, make_solver
from cdpr_damping.controllers import two_stage_pwm
robot = load_robot("planar-3c4t")
log = simulate(robot, two_stage_pwm(), np.array([0.03, -0.02, 0.05]), t_end=0.2)
rng = np.random.default_rng(3)
A = rng.normal(size=(12, 12)); H = A @ A.T + 0.5 * np.eye(12); f = rng.normal(size=12) * 3
sol = make_solver("bnb", H, block_size=4, warmup=False).solve(f)
print(json.dumps({"x": log.x[-1].tolist(), "u": sol.x.tolist(), "obj": sol.objective,
                  "status": sol.status}))
"""


def run(disable_jit: bool) -> dict:
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1" if disable_jit else "0"}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_plain_python_equals_compiled():
    plain, compiled = run(True), run(False)
    np.testing.assert_allclose(plain["x"], compiled["x"], rtol=0, atol=1e-12)
    assert plain["u"] == compiled["u"] and plain["status"] == compiled["status"] == "optimal"
    assert plain["obj"] == pytest.approx(compiled["obj"], rel=1e-12)
