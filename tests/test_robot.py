"""Robot files: loading by name and path, and clear errors for bad descriptions."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from cdpr_damping import RobotFileError, load_robot, shipped_robots
from cdpr_damping.kinematics import W_ax
from cdpr_damping.robotfile import robot_from_dict

PLANAR_FILE = (Path(__file__).parents[1] / "src" / "cdpr_damping" / "data" / "robots"
               / "planar-3c4t.toml")


def planar_dict() -> dict:
    return tomllib.loads(PLANAR_FILE.read_text())


def test_shipped_robots_listed():
    assert {"planar-3c4t", "spatial-8c8t"} <= set(shipped_robots())


def test_load_by_name_and_by_path(planar, tmp_path):
    by_path = load_robot(PLANAR_FILE)
    np.testing.assert_allclose(by_path.l2, planar.l2)
    assert planar.n == 3 and planar.n_c == 3 and planar.n_a == 4
    np.testing.assert_allclose(planar.thruster_directions[0], [2**-0.5, 2**-0.5])


def test_unknown_robot_name_lists_shipped():
    with pytest.raises(ValueError, match="planar-3c4t"):
        load_robot("no-such-robot")


def test_reference_tensions(planar):
    # docs/reference.md: tau_e = (8.422, 9.661, 17.088) N to 3 decimals
    np.testing.assert_allclose(planar.tau_e, [8.422, 9.661, 17.088], atol=5e-4)


def test_thruster_wrench_null_space(planar):
    W = W_ax(planar, planar.x_e)
    assert np.linalg.matrix_rank(W) == 3
    np.testing.assert_allclose(W @ np.ones(4), 0, atol=1e-12)


def test_spatial_thrusters_rank_and_positive_null_space(spatial):
    W = W_ax(spatial, spatial.x_e)
    assert W.shape == (6, 8) and np.linalg.matrix_rank(W) == 6
    np.testing.assert_allclose(W @ np.ones(8), 0, atol=1e-5)


def _mutate(path: str, value, tmp_path: Path, delete: bool = False) -> Path:
    """Write the planar file with one field changed (path like 'platform.mass')."""
    data = planar_dict()
    keys = path.split(".")
    node = data
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    last = keys[-1]
    if delete:
        del node[last]
    else:
        node[int(last) if last.isdigit() else last] = value
    out = tmp_path / "bad.toml"
    out.write_text(_dump(data))
    return out


def _dump(data: dict) -> str:
    """Minimal TOML writer for the robot schema (tables, arrays of tables, scalars, lists)."""
    def val(v):
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict):
            tables.append((f"[{k}]", v))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            tables.extend((f"[[{k}]]", item) for item in v)
        else:
            lines.append(f"{k} = {val(v)}")
    for header, table in tables:
        lines.append(header)
        lines.extend(f"{k} = {val(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("path", "value", "field", "words"),
    [
        ("platform.mass", -3.0, "platform.mass", "must be > 0"),
        ("platform.mass", 0.0, "platform.mass", "must be > 0"),
        ("cable_defaults.k_s", 0.0, "cables[0].k_s", "must be > 0"),
        ("cables.1.anchor", [1.0, 2.0, 3.0], "cables[1].anchor", "2 numbers"),
        ("thrusters.2.position", "left", "thrusters[2].position", "2 numbers"),
        ("platform.colour", "red", "platform.colour", "unknown key"),
        ("kind", "cubic", "kind", "planar"),
        ("cable_defaults.f_c", -1.0, "cables[0].f_c", "must be >= 0"),
        # unit mistakes (a random fuzz run: a thruster 1e6 m away and an angle of 1e300
        # degrees loaded; an anchor at 1e300 m printed numpy overflow warnings, then blamed
        # the equilibrium)
        ("thrusters.0.position", [1e6, 0.0], "thrusters[0].position[0]", "must be <= 10000"),
        ("thrusters.0.angle_deg", 1e300, "thrusters[0].angle_deg", "must be <= 360"),
        ("cables.0.anchor", [1e300, 2.0], "cables[0].anchor[0]", "must be <= 10000"),
        ("thrusters.1.T_max", 1e9, "thrusters[1].T_max", "must be <= 1e+06"),
    ],
)
def test_bad_field_gets_clear_error(tmp_path, path, value, field, words):
    bad = _mutate(path, value, tmp_path)
    with pytest.raises(RobotFileError) as err:
        load_robot(bad)
    msg = str(err.value)
    assert str(bad) in msg and field in msg and words in msg
    assert err.value.field == field


def test_zero_length_thruster_direction(tmp_path):
    data = planar_dict()
    del data["thrusters"][1]["angle_deg"]
    data["thrusters"][1]["direction"] = [0.0, 0.0]
    bad = tmp_path / "bad.toml"
    bad.write_text(_dump(data))
    with pytest.raises(RobotFileError, match=r"thrusters\[1\]\.direction.*non-zero length"):
        load_robot(bad)


def test_missing_platform_mass(tmp_path):
    bad = _mutate("platform.mass", None, tmp_path, delete=True)
    with pytest.raises(RobotFileError, match="platform.mass.*missing"):
        load_robot(bad)


def test_slack_equilibrium_is_rejected():
    data = planar_dict()
    # all anchors on one side: the platform cannot hang at y = 0 with positive tensions
    data["cables"][0]["anchor"] = [1.0, 2.0]
    data["cables"][2]["anchor"] = [2.0, 2.0]
    with pytest.raises(RobotFileError, match="non-positive cable tension"):
        robot_from_dict(data, "slack.toml")


def test_singular_wrench_matrix_is_rejected():
    data = planar_dict()
    # every cable through G along the same line: W_c has rank 1
    for c in data["cables"]:
        c["anchor"] = [0.0, 2.0]
        c["attachment"] = [0.0, 0.0]
    with pytest.raises(RobotFileError, match="singular"):
        robot_from_dict(data, "singular.toml")


def test_toml_syntax_error_names_file(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = \n")
    with pytest.raises(RobotFileError, match="broken.toml"):
        load_robot(bad)


def test_free_lengths_give_same_equilibrium(planar):
    data = planar_dict()
    del data["equilibrium"]["pose"]
    for c, l2 in zip(data["cables"], planar.l2, strict=True):
        c["free_length"] = float(l2)
    robot = robot_from_dict(data)
    np.testing.assert_allclose(robot.x_e, 0.0, atol=1e-10)
    np.testing.assert_allclose(robot.tau_e, planar.tau_e, rtol=1e-9)


def test_bad_spatial_inertia_and_zero_length_cable(spatial):
    import tomllib

    from cdpr_damping.tomlio import data_dir

    data = tomllib.loads((data_dir("robots") / "spatial-8c8t.toml").read_text())
    data["platform"]["inertia"] = [1.0, "a", 2.0]
    with pytest.raises(RobotFileError, match=r"platform.inertia.*3x3"):
        robot_from_dict(data, "s.toml")
    data = planar_dict()
    data["cables"][0]["anchor"] = [-0.25, -0.05]  # on its attachment at x_e = 0
    with pytest.raises(RobotFileError, match=r"cables\[0\].anchor.*zero cable length"):
        robot_from_dict(data, "z.toml")
