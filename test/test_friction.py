"""The controller's friction model, motor side (paper eq. 7, SPEC §3.2)."""

import pytest

from tsic_ros.control.friction import FrictionModel

DV, TFC, DZ = 2e-5, 0.0011, 3.0  # paper Table II and the dead zone of Fig. 4


@pytest.fixture
def model():
    return FrictionModel(DV, TFC, DZ)


@pytest.mark.parametrize('omega', [0.0, 1e-9, -1e-9, 1.5, -2.9, DZ, -DZ])
def test_zero_inside_dead_zone_including_its_edge(model, omega):
    assert model.torque(omega) == 0.0


@pytest.mark.parametrize('omega', [DZ + 1e-9, 3.5, 10.0, 250.0])
def test_viscous_plus_coulomb_outside_dead_zone(model, omega):
    assert model.torque(omega) == pytest.approx(DV * omega + TFC, rel=1e-12)
    assert model.torque(-omega) == pytest.approx(-(DV * omega + TFC), rel=1e-12)


def test_sign_follows_speed(model):
    assert model.torque(5.0) > 0.0
    assert model.torque(-5.0) < 0.0


def test_viscous_slope(model):
    w1, w2 = 10.0, 400.0
    assert (model.torque(w2) - model.torque(w1)) / (w2 - w1) == pytest.approx(DV, rel=1e-9)
    assert (model.torque(-w2) - model.torque(-w1)) / (w1 - w2) == pytest.approx(DV, rel=1e-9)


def test_jump_at_dead_zone_edge_is_full_coulomb_plus_viscous(model):
    assert model.torque(DZ * (1 + 1e-12)) == pytest.approx(TFC + DV * DZ, rel=1e-9)


def test_no_dead_zone_gives_plain_eq7():
    m = FrictionModel(DV, TFC, 0.0)
    assert m.torque(0.0) == 0.0
    assert m.torque(1e-6) == pytest.approx(TFC + DV * 1e-6)
    assert m.torque(-1e-6) == pytest.approx(-TFC - DV * 1e-6)
