"""kinematics.locomotion: exact synthetic paths with known answers (each expected value is worked out here
from the path's construction, not read back from the code)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import kinematics as kin
from kinematics.locomotion import MIN_SPEED_M_S

pytestmark = pytest.mark.unit

BODY = kin.RobotGeometry().body_length_m  # 0.70 m


def _line(start: tuple[float, float], end: tuple[float, float], n: int = 201) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    xy = np.asarray(start) + s * (np.asarray(end) - np.asarray(start))
    return np.column_stack([xy, np.full(n, 0.03)])  # a z column, which the metrics ignore


def test_a_straight_path_head_first_gives_the_exact_body_lengths_per_cycle() -> None:
    t = np.linspace(0.0, 10.0, 201)
    com = _line((0.0, 0.0), (0.84, 0.0))
    heading = np.zeros_like(t)
    m = kin.locomotion_metrics(t, com, heading, np.full_like(t, 2.0), body_length_m=BODY, mass_kg=1.5,
                               cycles=0.5 * 10.0)  # 0.5 Hz for 10 s
    assert m.displacement.distance_m == pytest.approx(0.84, abs=1e-12)
    # 0.84 m / (0.70 m x 5 cycles) = 0.24 body lengths per cycle
    assert m.body_lengths_per_cycle == pytest.approx(0.24, abs=1e-12)
    assert m.displacement.axis_angle == pytest.approx(0.0, abs=1e-12)
    assert m.displacement.along_m == pytest.approx(0.84) and m.displacement.across_m == pytest.approx(0.0)
    assert m.path_length_m == pytest.approx(0.84) and m.mean_speed_m_s == pytest.approx(0.084)
    assert m.heading_change == 0.0 and m.duration_s == 10.0
    # 2 W / (1.5 kg x g x 0.084 m/s)
    assert m.cost_of_transport.value == pytest.approx(2.0 / (1.5 * 9.80665 * 0.084), rel=1e-12)
    assert m.cost_of_transport.reason is None and m.lattice is None


def test_the_angle_to_the_axis_is_relative_to_the_body_not_the_world() -> None:
    # heading +x, moving +y: sideways, to the axis' left
    side = kin.com_displacement(_line((0.0, 0.0), (0.0, 0.3), 41), np.zeros(41))
    assert math.degrees(side.axis_angle) == pytest.approx(90.0, abs=1e-9)
    assert side.across_m == pytest.approx(0.3) and side.along_m == pytest.approx(0.0, abs=1e-12)
    # heading +y (90 deg), moving -x: sideways again (to its left), though the world direction is 180 deg
    side2 = kin.com_displacement(_line((0.0, 0.0), (-0.3, 0.0), 41), np.full(41, math.pi / 2))
    assert math.degrees(side2.axis_angle) == pytest.approx(90.0, abs=1e-9)
    assert math.degrees(side2.direction) == pytest.approx(180.0) and side2.across_m == pytest.approx(0.3)
    # heading +y, moving +y: along the axis head-first; heading +x moving -x: tail-first
    assert kin.com_displacement(_line((0, 0), (0, 0.3), 41), np.full(41, math.pi / 2)).axis_angle == \
        pytest.approx(0.0, abs=1e-12)
    back = kin.com_displacement(_line((0, 0), (-0.2, 0), 41), np.zeros(41))
    assert math.degrees(back.axis_angle) == pytest.approx(180.0) and back.along_m == pytest.approx(-0.2)
    # 30 deg off a 45 deg axis, measured against the axis' mean over the segment (40 to 50 deg)
    axis = np.radians(np.linspace(40.0, 50.0, 41))
    d = np.radians(75.0)
    off = kin.com_displacement(_line((0, 0), (0.5 * math.cos(d), 0.5 * math.sin(d)), 41), axis)
    assert math.degrees(off.mean_heading) == pytest.approx(45.0)
    assert math.degrees(off.axis_angle) == pytest.approx(30.0)
    assert off.across_m == pytest.approx(0.5 * math.sin(math.radians(30.0)))


def test_a_rotation_in_place_turns_whole_turns_and_goes_nowhere() -> None:
    t = np.linspace(0.0, 30.0, 3001)
    turned = np.linspace(0.0, 3 * 2 * math.pi, t.shape[0])  # three whole turns to the left
    heading = (turned + math.pi) % (2 * math.pi) - math.pi  # what the twin reports: wrapped
    # the CoM sways on a 0.2 mm circle while the body spins
    com = np.column_stack([2e-4 * np.cos(turned), 2e-4 * np.sin(turned)])
    m = kin.locomotion_metrics(t, com, heading, np.full_like(t, 1.0), body_length_m=BODY, mass_kg=1.5,
                               cycles=None)
    assert math.degrees(m.heading_change) == pytest.approx(1080.0, abs=1e-9)
    assert m.displacement.distance_m == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(m.displacement.axis_angle) and math.isnan(m.displacement.direction)
    assert m.path_length_m == pytest.approx(3 * 2 * math.pi * 2e-4, rel=1e-3)
    assert math.isnan(m.body_lengths_per_cycle)  # no wave cycles: nothing per cycle
    assert m.cost_of_transport.value == math.inf
    assert "did not move" in (m.cost_of_transport.reason or "")
    # clockwise is negative
    assert math.degrees(kin.heading_change(-turned[:1001])) == pytest.approx(-360.0)


def test_the_mean_heading_is_taken_unwrapped_across_plus_minus_pi() -> None:
    swing = math.pi + np.radians(10.0) * np.sin(np.linspace(0, 4 * math.pi, 400))
    wrapped = (swing + math.pi) % (2 * math.pi) - math.pi  # jumps between +-180
    assert abs(kin.mean_heading(wrapped)) == pytest.approx(math.pi, abs=1e-3)  # not 0
    assert kin.heading_change(wrapped) == pytest.approx(swing[-1] - swing[0], abs=1e-12)


def test_cost_of_transport_from_known_power_mass_and_speed() -> None:
    cot = kin.cost_of_transport(3.0, mass_kg=1.5, speed_m_s=0.1)
    assert cot.value == pytest.approx(3.0 / (1.5 * 9.80665 * 0.1), rel=1e-12)  # 2.0394
    assert cot.value == pytest.approx(2.0394, abs=1e-4)
    assert kin.cost_of_transport(3.0, mass_kg=1.5, speed_m_s=0.1, g_m_s2=10.0).value == pytest.approx(2.0)
    still = kin.cost_of_transport(3.0, mass_kg=1.5, speed_m_s=MIN_SPEED_M_S / 2)
    assert still.value == math.inf and still.reason is not None
    with pytest.raises(ValueError, match="mass_kg must be a finite number > 0"):
        kin.cost_of_transport(3.0, mass_kg=0.0, speed_m_s=0.1)
    # the mean power is time-weighted: P = 2 t over [0, 2] s has mean 2 W however unevenly it is sampled
    t = np.array([0.0, 0.1, 0.15, 1.0, 1.9, 2.0])
    assert kin.time_mean(t, 2 * t) == pytest.approx(2.0, abs=1e-12)
    assert np.mean(2 * t) != pytest.approx(2.0, abs=0.1)  # the plain mean would be wrong here


def test_mean_speed_is_net_progress_and_the_path_counts_the_sway() -> None:
    t = np.linspace(0.0, 8.0, 9)
    # a zig-zag: 8 legs of 0.05 m forward and 0.05 m across, alternately left and right
    x = 0.05 * np.arange(9)
    y = 0.05 * (np.arange(9) % 2)
    xy = np.column_stack([x, y])
    assert kin.mean_speed(t, xy) == pytest.approx(0.4 / 8.0)
    assert kin.path_length(xy) == pytest.approx(8 * 0.05 * math.sqrt(2))


def test_lattice_traversal_names_when_the_head_and_the_whole_body_got_through() -> None:
    t = np.linspace(0.0, 20.0, 2001)
    head = 0.1 * t  # 0.1 m/s head-first
    modules = head[:, None] - np.arange(6) * (BODY / 6) - BODY / 12  # six centres trailing the head
    end = 1.2
    lat = kin.lattice_traversal(t, head, lattice_end_m=end, modules_x=modules)
    assert lat.head_through and lat.t_head_through_s == pytest.approx(12.0, abs=0.011)
    assert lat.max_head_x_m == pytest.approx(2.0)
    # the tail centre is BODY - BODY/12 behind the head: through once the head is past 1.2 + 0.6417
    assert lat.body_through and lat.t_body_through_s == pytest.approx((end + BODY * 11 / 12) / 0.1, abs=0.011)
    short = kin.lattice_traversal(t[:1000], head[:1000], lattice_end_m=end)
    assert not short.head_through and math.isnan(short.t_head_through_s) and short.body_through is None
    assert short.max_head_x_m == pytest.approx(head[999])


def test_bad_samples_are_named() -> None:
    t = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="strictly increasing"):
        kin.mean_speed(t[::-1], np.zeros((5, 2)))
    with pytest.raises(ValueError, match="com must be finite"):
        kin.com_displacement(np.full((5, 3), np.nan), np.zeros(5))
    with pytest.raises(ValueError, match=r"heading must have shape \(5,\)"):
        kin.com_displacement(np.zeros((5, 3)), np.zeros(4))
    with pytest.raises(ValueError, match="body_length_m"):
        kin.body_lengths_per_cycle(1.0, body_length_m=0.0, cycles=2.0)
    assert math.isnan(kin.body_lengths_per_cycle(1.0, body_length_m=0.7, cycles=0.0))
