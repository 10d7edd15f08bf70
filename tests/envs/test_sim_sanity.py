"""Nominal figures of muscle_sim.md section 5, reproduced by the simulator (with tolerances)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import sim_checks as C
from tracker_lite.envs.params import RAD, MuscleParams, human, manip
from tracker_lite.envs.sim import MuscleSim, free_contraction, static_force


@pytest.mark.parametrize("p_kpa, expect", [(100, 0.126), (200, 0.180), (300, 0.208), (500, 0.237)])
def test_free_contraction(p_kpa, expect):
    assert free_contraction(MuscleParams(), p_kpa * 1e3) == pytest.approx(expect, abs=0.002)


@pytest.mark.parametrize("p_kpa, expect", [(100, 2.9), (300, 9.6), (500, 16.4)])
def test_blocked_force(p_kpa, expect):
    assert static_force(MuscleParams(), 0.0, p_kpa * 1e3) == pytest.approx(expect, abs=0.1)


def test_dead_zone_starts_near_37_kpa():
    m = MuscleParams()
    assert static_force(m, 0.05, 35e3) <= 0.0 < static_force(m, 0.05, 40e3)


@pytest.mark.parametrize("pf, pe, expect", [(200, 0, 40.9), (0, 100, -4.7), (200, 200, 6.5)])
def test_human_static_angles(pf, pe, expect):
    sim = MuscleSim(human())
    assert sim.equilibrium(pf * 1e3, pe * 1e3) / RAD == pytest.approx(expect, abs=0.1)


@pytest.mark.parametrize("pf, pe, expect", [(100, 200, -25.1), (150, 150, 0.0), (250, 250, 0.0)])
def test_manip_static_angles(pf, pe, expect):
    sim = MuscleSim(manip())
    assert sim.equilibrium(pf * 1e3, pe * 1e3) / RAD == pytest.approx(expect, abs=0.1)


def test_manip_full_flexor_hits_the_stop():
    sim = MuscleSim(manip())
    assert 45.0 <= sim.equilibrium(300e3, 0.0) / RAD <= 46.0


@pytest.mark.parametrize("p_kpa, expect", [(100, 0.046), (200, 0.072), (300, 0.098)])
def test_manip_cocontraction_stiffness(p_kpa, expect):
    sim = MuscleSim(C.with_joint(manip(), k_j=0.0))
    tau = 1e-4
    k = tau / (sim.equilibrium(p_kpa * 1e3, p_kpa * 1e3, tau) - sim.equilibrium(p_kpa * 1e3, p_kpa * 1e3))
    assert k == pytest.approx(expect, abs=0.002)


def test_human_step_response():
    """p_f 0 -> 200 kPa with T_d = 0: 63 % pressure in 40 ms; 29.6 / 37.7 / 39.4 deg at 0.1/0.2/0.3 s."""
    P = C.with_muscles(human(), t_delay=0.0)
    t, p = C.pressure_trace(P, 200.0, 0.1)
    assert t[np.argmax(p >= 0.632 * 200e3)] == pytest.approx(0.040, abs=P.dt)
    x = C.run(MuscleSim(P), [(200.0, 0.0)] * 3)
    assert x[:, 0] == pytest.approx([29.6, 37.7, 39.4], abs=0.2)


def test_human_hysteresis_loops():
    """0 -> 250 -> 0 kPa flexor sweep, p_e = 50 kPa: area 1210 / 1022 deg kPa at 6 / 20 s."""
    P = human()
    a6, _ = C.loop(P, 6.0)
    a20, gap = C.loop(P, 20.0)
    assert a6 == pytest.approx(1210, rel=0.05) and a20 == pytest.approx(1022, rel=0.05)
    assert gap > 0
    b6, _ = C.loop(C.no_hysteresis(P), 6.0)
    b20, _ = C.loop(C.no_hysteresis(P), 20.0)
    assert b6 == pytest.approx(351, rel=0.15) and b20 == pytest.approx(103, rel=0.15)


def test_friction_loop_grows_with_pressure_at_muscle_level():
    """Property 9 (muscle level): the force-loop width 2 F_c(p) grows with p."""
    from tracker_lite.envs.sim import friction_force
    m = MuscleParams()
    f = [friction_force(m, p) for p in (50e3, 100e3, 200e3, 300e3)]
    assert all(b > a for a, b in zip(f, f[1:]))
    assert friction_force(replace(m, h=0.0), 300e3) == m.f_c0
