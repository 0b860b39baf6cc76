"""Scenario library: the ISO 3888-1 course against its cones, and every scenario well formed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.sim.params import VehicleParams
from dbw_gateway.sim.path import ReferencePath
from dbw_gateway.sim.scenarios import SCENARIOS, Profile, get_scenario, iso3888_lane_widths


def test_iso3888_lane_widths_follow_the_standard_for_the_mkz():
    w1, w3, w5 = iso3888_lane_widths(1.86)
    assert (w1, w3, w5) == pytest.approx((1.1 * 1.86 + 0.25, 1.2 * 1.86 + 0.25, 3.0))


def test_dlc_layout_is_the_iso_course_in_200_m():
    dlc = get_scenario("dlc")
    entry, side, exit_ = dlc.lanes
    assert entry.x_end - entry.x_start == pytest.approx(15.0)
    assert side.x_start - entry.x_end == pytest.approx(30.0)
    assert side.x_end - side.x_start == pytest.approx(25.0)
    assert exit_.x_start - side.x_end == pytest.approx(25.0)
    assert exit_.x_end - exit_.x_start == pytest.approx(15.0)
    assert side.y_right - entry.y_right == pytest.approx(3.5)
    assert dlc.path.x[-1] - dlc.path.x[0] == pytest.approx(200.0)
    assert dlc.speed(0.0) == pytest.approx(30.0 / 3.6)
    # entry and exit on the same line
    assert dlc.path.y[0] == pytest.approx(0.0, abs=1e-6)
    assert dlc.path.y[-1] == pytest.approx(0.0, abs=1e-6)
    # every cone sits on a lane boundary
    bounds = {round(v, 9) for lane in dlc.lanes for v in (lane.y_right, lane.y_left)}
    assert {round(float(c), 9) for c in dlc.cones[:, 1]} <= bounds
    assert len(dlc.cones) == 18


def test_dlc_reference_path_keeps_a_car_width_inside_the_cones():
    """Along each gated section a car centred on the path, heading along it, clears both cone lines."""
    dlc = get_scenario("dlc")
    half_width = VehicleParams().width_m / 2
    path = dlc.path
    for lane in dlc.lanes:
        inside = (path.x >= lane.x_start) & (path.x <= lane.x_end)
        assert inside.sum() > 100
        y = path.y[inside]
        # body half-width measured across the path's heading
        reach = half_width * np.abs(np.cos(path.heading[inside]))
        assert np.all(y - reach > lane.y_right), lane.name
        assert np.all(y + reach < lane.y_left), lane.name
        # and the path is on the lane centre line to within 10 cm there
        assert np.max(np.abs(y - 0.5 * (lane.y_left + lane.y_right))) < 0.10, lane.name


def test_dlc_with_falcone_blend_constants_misses_the_gates():
    """blend_edge = 1.2 (Falcone et al.) leaves the path 8 % of the offset short at the gate edges."""
    dlc = get_scenario("dlc", blend_edge=1.2)
    side = dlc.lanes[1]
    at_gate = np.interp(side.x_start, dlc.path.x, dlc.path.y)
    centre = 0.5 * (side.y_left + side.y_right)
    assert centre - at_gate == pytest.approx(centre * (1 - math.tanh(1.2)) / 2 + 0.0, rel=0.05)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_is_well_formed(name):
    sc = get_scenario(name)
    assert sc.name == name and sc.description
    assert sc.path.length > 100.0
    assert 0 < sc.end_s <= sc.path.length
    assert sc.max_duration_s > sc.end_s / max(sc.speed.values)
    assert all(v > 0 for v in sc.speed.values)
    assert np.all(np.isfinite(sc.path.curvature))
    # the road stays drivable within |δf| < 0.4 rad: curvature below tan(0.4)/L
    assert np.max(np.abs(sc.path.curvature)) < math.tan(0.4) / VehicleParams().wheelbase_m


def test_uturn_turns_around_and_slopes_have_grades():
    uturn = get_scenario("uturn")
    heading_change = uturn.path.heading[-1] - uturn.path.heading[0]
    assert heading_change == pytest.approx(math.pi, abs=0.02)
    slopes = get_scenario("slopes", grade_pct=5.0)
    assert max(slopes.grade.values) == pytest.approx(0.05)
    assert min(slopes.grade.values) == pytest.approx(-0.05)


def test_rich_drive_is_minutes_long_with_varied_speed_and_steering():
    rich = get_scenario("rich")
    speeds = np.array(rich.speed.values)
    assert rich.path.length / speeds.mean() > 120.0
    assert speeds.max() - speeds.min() > 5.0
    assert np.max(np.abs(rich.path.curvature)) > 0.08
    assert get_scenario("rich", seed=8).path.length != rich.path.length
    np.testing.assert_array_equal(get_scenario("rich").path.x, rich.path.x)


def test_unknown_scenario_or_parameter_is_a_user_error():
    with pytest.raises(UserError, match="unknown"):
        get_scenario("moose")
    with pytest.raises(UserError, match="bad parameter"):
        get_scenario("dlc", wibble=3)


def test_profile_interpolates_and_holds():
    prof = Profile([0.0, 10.0], [1.0, 3.0])
    assert prof(-5.0) == 1.0 and prof(5.0) == pytest.approx(2.0) and prof(50.0) == 3.0


def test_path_projection_gives_signed_lateral_error():
    xs = np.linspace(0.0, 50.0, 501)
    path = ReferencePath(xs, np.zeros_like(xs))
    index, s, err = path.project(20.05, 0.7, hint=0)
    assert s == pytest.approx(20.05) and err == pytest.approx(0.7)
    _, _, err = path.project(20.05, -0.3, hint=index)
    assert err == pytest.approx(-0.3)
    np.testing.assert_allclose(path.lateral_errors([1.0, 2.0, 3.0], [0.1, -0.2, 0.3]), [0.1, -0.2, 0.3])
