"""Ground types as data (issue 16): the curves meet their sources, terrain segments carry grounds,
bad ground data is one line naming the field (exit status 2 in the CLI)."""

import math
import subprocess
import sys

import pytest

from offroad_mpc.core.errors import InputError
from offroad_mpc.core.grounds import builtin_grounds, ground, parse_grounds
from offroad_mpc.core.params import RobotParams
from offroad_mpc.core.scenario import Scenario
from offroad_mpc.core.terrain import Terrain, named_terrain, parse_terrain
from offroad_mpc.physics import laws

REQUIRED = {"rigid", "asphalt_dry", "asphalt_wet", "concrete_dry", "concrete_wet", "gravel", "earth_dry", "grass",
            "sand_loose", "snow_packed", "ramp_uncoated", "ramp_coated"}

# (s_peak, mu_peak, mu(1)) from the sources named in data/grounds.toml: Burckhardt's parameter table
# (Burckhardt 1993, in Kiencke & Nielsen, Automotive Control Systems, 2005) for the dry and wet
# asphalt, dry concrete and snow; Wong, Theory of Ground Vehicles (2001), Table 1.3 (peak, sliding)
# with the stated s_peak for wet concrete, gravel and dry earth; wet grass: sliding 0.2 (Noon 1994)
PUBLISHED = {
    "asphalt_dry": (0.17, 1.17, 0.76),
    "asphalt_wet": (0.13, 0.80, 0.51),
    "concrete_dry": (0.16, 1.09, 0.66),
    "concrete_wet": (0.13, 0.80, 0.70),
    "gravel": (0.20, 0.60, 0.55),
    "earth_dry": (0.20, 0.68, 0.65),
    "grass": (0.20, 0.24, 0.20),
    "snow_packed": (0.06, 0.19, 0.13),
}


def test_every_required_ground_is_there_with_a_source():
    grounds = builtin_grounds()
    assert REQUIRED <= set(grounds)
    for g in grounds.values():
        assert len(g.source) > 20, g.name


@pytest.mark.parametrize("name", list(PUBLISHED))
def test_fitted_curves_meet_their_sources(name):
    g = ground(name)
    s_peak, mu_peak, sliding = PUBLISHED[name]
    s, m = laws.burckhardt_peak(g.c1, g.c2, g.c3)
    assert s == pytest.approx(s_peak, abs=0.005)
    assert m == pytest.approx(mu_peak, abs=0.005)
    assert laws.burckhardt_friction(1.0, g.c1, g.c2, g.c3) == pytest.approx(sliding, abs=0.005)


def test_loose_sand_follows_the_janosi_hanamoto_shear_curve():
    """F / W = tan(28 deg) (1 - K/(s L) (1 - exp(-s L / K))), K = 2.5 cm, L = 4 cm (Wong 2001, ch. 2):
    the curve matches its slope at s = 0 and its value at s = 1 to 1 %, and rises all the way."""
    g = ground("sand_loose")
    k, length, top = 0.025, 0.04, math.tan(math.radians(28.0))
    shear = top * (1.0 - k / length * (1.0 - math.exp(-length / k)))
    assert laws.burckhardt_friction(1.0, g.c1, g.c2, g.c3) == pytest.approx(shear, rel=0.01)
    assert laws.burckhardt_friction_slope(0.0, g.c1, g.c2, g.c3) == pytest.approx(top * length / (2 * k), rel=0.02)
    assert laws.burckhardt_peak(g.c1, g.c2, g.c3)[0] == 1.0


def test_thesis_ramps_are_calibrated_to_the_12_degree_observation():
    p = RobotParams()
    f = p.rolling_resistance
    for name, degrees in (("ramp_uncoated", 12.5), ("ramp_coated", 25.0)):
        g = ground(name)
        _, peak = laws.burckhardt_peak(g.c1, g.c2, g.c3)
        assert peak * p.driven_weight_share == pytest.approx(f + math.tan(math.radians(degrees)), abs=1e-4), name
        # the shape of dry concrete (Burckhardt): same c2, same s_peak
        assert g.c2 == ground("concrete_dry").c2


def test_segments_carry_grounds_from_toml_strings_and_csv(tmp_path):
    scenario = Scenario.create(terrain={"segments": [(1.0, 0.0, "gravel"), (2.0, -20.0), (1.0, 10.0, "grass")],
                                        "ground": "asphalt_dry"})
    assert scenario.build_terrain().ground_names == ("gravel", "asphalt_dry", "grass")
    assert Scenario.create(terrain={"name": "ditch", "ground": "snow_packed"}).build_terrain().ground_names == ("snow_packed",) * 4
    assert parse_terrain("ditch:-47,13:gravel").ground_names == ("gravel",) * 4
    assert parse_terrain("ditch:-47,13").rigid and named_terrain("ditch").rigid
    assert parse_terrain("ramp-47-13:rig").ground_names == ("ramp_uncoated", "ramp_uncoated", "ramp_coated", "ramp_uncoated")
    path = tmp_path / "road.csv"
    path.write_text("distance_m,elevation_m,ground\n0,0,gravel\n1,0,grass\n2,0.5,grass\n3,0.5,gravel\n")
    terrain = Terrain.from_csv(path)
    assert terrain.ground_names == ("gravel", "grass", "grass")
    assert terrain.ground_at(0.5).name == "gravel" and terrain.ground_at(1.5).name == "grass"
    # a scenario's own ground beside the built-in ones
    own = Scenario.create(grounds={"clay": {"c1": 0.5, "c2": 20.0, "c3": 0.1, "rolling_resistance": 0.06,
                                            "source": "test"}}, terrain={"name": "ditch", "ground": "clay"})
    assert own.build_terrain().ground_names == ("clay",) * 4


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: parse_terrain("ditch:-47,13:mud"), "ground = 'mud' is unknown"),
        (lambda: Scenario.create(terrain={"segments": [(1.0, 0.0, "lava")]}).build_terrain(), "terrain.segments[0].ground"),
        (lambda: parse_grounds({"bad": {"c1": -0.5, "c2": 20.0, "c3": 0.1}}), "grounds.bad.c1"),
        (lambda: parse_grounds({"bad": {"c1": 0.0, "c2": 20.0, "c3": 0.1}}), "grounds.bad.c1"),
        (lambda: parse_grounds({"bad": {"c1": 0.5, "c2": 0.1, "c3": 0.2}}), "grounds.bad.c3"),  # no peak
        (lambda: parse_grounds({"bad": {"c1": 0.5, "c2": 1.0, "c3": 0.4}}), "grounds.bad.c3"),  # mu(1) <= 0
        (lambda: parse_grounds({"bad": {"c1": 0.5, "c2": 20.0}}), "grounds.bad"),
        (lambda: parse_grounds({"bad": {"c1": 0.5, "c2": 20.0, "c3": 0.1, "mu": 1}}), "grounds.bad.mu"),
        (lambda: Terrain.from_segments([(1.0, 0.0, "rigid"), (1.0, 0.0, "gravel")]), "cannot be mixed"),
    ],
)
def test_bad_ground_data_is_one_line_naming_the_field(build, field):
    with pytest.raises(InputError) as error:
        build()
    message = str(error.value)
    assert field in message and "\n" not in message


def test_cli_refuses_bad_ground_data_with_exit_status_2(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("[grounds.flat]\nc1 = 0.5\nc2 = 0.1\nc3 = 0.2\n")
    for arguments in (("--terrain", "ditch:-47,13:mud"), ("--config", str(config))):
        result = subprocess.run([sys.executable, "-m", "offroad_mpc.cli", "run", "-s", "open_loop_voltage", "-q",
                                 "--no-figures", "--output", str(tmp_path), *arguments],
                                capture_output=True, text=True, timeout=300)
        assert result.returncode == 2
        assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
