"""The link's own weight and its payload, as the controller models them (issue 9).

The MEDOB estimates every load-side torque that is not the motor's, the link's weight
included. Without a model the Kf schedule takes that weight for contact and lets the arm
yield to it; with one, τ̂ext − τ̂g is what the schedule and the impedance see.
"""

__all__ = ['GravityModel']

import math

from tsic_ros.constants import GRAVITY_M_S2


class GravityModel:
    """`τ̂g = g·(m_link·r_com + m_payload·r_payload)·cos(θl − θh)`, N·m at the load.

    θh is the load angle at which the link is horizontal; the weight pushes against
    positive motion there (the sign of τext, SPEC §3).

    :param link_mass_kg: link mass, kg
    :param link_com_m: distance of the link's centre of mass from the axis, m
    :param payload_mass_kg: payload mass, kg
    :param payload_radius_m: distance of the payload from the axis, m
    :param horizontal_rad: load angle where the link is horizontal, rad
    """

    def __init__(self, link_mass_kg, link_com_m, payload_mass_kg, payload_radius_m,
                 horizontal_rad):
        self.mgl_nm = GRAVITY_M_S2 * (link_mass_kg * link_com_m
                                      + payload_mass_kg * payload_radius_m)
        self._horizontal = horizontal_rad

    def torque(self, theta_l_rad):
        """Modelled gravity torque in N·m at load angle `theta_l_rad`."""
        return self.mgl_nm * math.cos(theta_l_rad - self._horizontal)
