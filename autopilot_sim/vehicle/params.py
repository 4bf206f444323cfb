"""Configuration sections of the simulated airframe: rigid body and motors, aerodynamic effects,
collision limits (pydantic sections built with ``floorhop.config.param``).

The defaults describe the paper's vehicle class (Shen, Michael, Kumar, ICRA 2011, Sect. II): an
AscTec Pelican carrying the laser, mirrors, camera and computer, about 1.6 kg, 0.21 m arms,
10-inch propellers, roughly 0.6 m across. Rotor coefficients follow the RotorS Pelican model
(thrust k_f = 9.1e-6 N/(rad/s)^2, moment constant 0.016 m); ``w_max`` is chosen so the hover
command is u ~ 0.57 (thrust is proportional to u^2 at steady state, see ``quadrotor.py``).
The inertia is an estimate for the loaded frame (not a published measurement).

Sections: :class:`QuadrotorParams`, :class:`AeroConfig` (one sub-section per effect of the
paper's Sect. III-D disturbances), :class:`CollisionConfig`, and :class:`VehicleConfig` that
groups them for the simulator's configuration tree (key ``vehicle``).
"""

from __future__ import annotations

import math

from floorhop.config import Section, param
from pydantic import Field, model_validator


class QuadrotorParams(Section):
    """Rigid body, rotors and motors of a PX4 quad-X airframe (SI units, body frame FRD)."""

    mass_kg: float = param(1.6, "total mass with payload", unit="kg", gt=0.0)
    inertia_xx_kg_m2: float = param(0.022, "moment of inertia about body x (roll)", unit="kg m^2", gt=0.0)
    inertia_yy_kg_m2: float = param(0.022, "moment of inertia about body y (pitch)", unit="kg m^2", gt=0.0)
    inertia_zz_kg_m2: float = param(0.040, "moment of inertia about body z (yaw)", unit="kg m^2", gt=0.0)
    arm_length_m: float = param(0.21, "distance from the centre of mass to each rotor axis (quad-X, 45 deg)",
                                unit="m", gt=0.0)
    rotor_radius_m: float = param(0.127, "propeller radius (10-inch props)", unit="m", gt=0.0)
    k_f_n_s2_rad2: float = param(9.1e-6, "thrust coefficient: thrust_i = k_f * w_i^2", unit="N/(rad/s)^2", gt=0.0)
    k_m_nm_s2_rad2: float = param(1.456e-7, "rotor drag-torque coefficient: |yaw torque_i| = k_m * w_i^2",
                                  unit="N m/(rad/s)^2", ge=0.0)
    w_max_rad_s: float = param(1150.0, "rotor speed at command u = 1 (w_target = u * w_max)", unit="rad/s", gt=0.0)
    motor_tau_s: float = param(0.025, "first-order motor time constant (63% of a step in tau)", unit="s", gt=0.0)
    rotor_drag_n_s_m_rad: float = param(
        1.5e-4, "rotor drag: body-horizontal force = -c * sum(w_i) * v_body_xy (air-relative)",
        unit="N/(m/s)/(rad/s)", ge=0.0)
    airframe_drag_n_s2_m2: float = param(0.03, "quadratic airframe drag: force = -c * |v| * v (air-relative)",
                                         unit="N/(m/s)^2", ge=0.0)
    angular_drag_nm_s_rad: float = param(1e-3, "linear aerodynamic damping of body rates", unit="N m/(rad/s)", ge=0.0)
    gravity_m_s2: float = param(9.80665, "gravitational acceleration (NED +z)", unit="m/s^2", gt=0.0)
    gear_height_m: float = param(0.10, "height of the centre of mass above the floor when resting on the gear",
                                 unit="m", ge=0.0)
    gear_radius_m: float = param(0.15, "lever arm of the gear's feet for yaw friction", unit="m", ge=0.0)
    ground_friction: float = param(0.6, "Coulomb friction coefficient between gear and floor", ge=0.0)

    def hover_command(self) -> float:
        """Normalised motor command that hovers out of ground effect (same on all four motors)."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.k_f_n_s2_rad2)) / self.w_max_rad_s


class GroundEffectConfig(Section):
    """Thrust increase near the floor, Cheeseman-Bennett: T_IGE/T_OGE = 1 / (1 - (R / 4z)^2), capped."""

    enabled: bool = param(True, "apply ground effect")
    max_ratio: float = param(1.3, "cap on T_IGE/T_OGE (the formula diverges at z = R/4)", ge=1.0)
    max_height_m: float = param(1.5, "no ground effect above this height of the rotors over the floor", unit="m",
                                gt=0.0)


class CeilingEffectConfig(Section):
    """Thrust increase under a ceiling (pulls the vehicle up): T_ICE/T_OCE = 1 / (1 - (R/(d + k2 R))^2 / k1),
    the form of Sanchez-Cuevas et al. (ICUAS 2017); d is the rotor-to-ceiling distance. k2 is in rotor
    radii; the defaults give about +14% at d = R/2 and +2% at d = 2R."""

    enabled: bool = param(True, "apply ceiling effect")
    k1: float = param(6.924, "ceiling-effect coefficient k1 (dimensionless)", gt=1.0)
    k2_radii: float = param(0.6, "ceiling-effect offset k2, in rotor radii", gt=0.0)
    max_ratio: float = param(1.6, "cap on T_ICE/T_OCE", ge=1.0)
    max_distance_m: float = param(1.5, "no ceiling effect beyond this distance to the ceiling", unit="m", gt=0.0)


class WallEffectConfig(Section):
    """Small lateral force near a wall: F = gain * T * exp(-(d - r_tip)/decay) along the wall direction
    (towards the wall by default), capped at gain * T; r_tip = arm length + rotor radius."""

    enabled: bool = param(True, "apply the wall-proximity force")
    gain: float = param(0.02, "force at the rotor tip's distance, as a fraction of total thrust", ge=0.0, le=0.5)
    decay_m: float = param(0.25, "exponential decay length of the force with distance", unit="m", gt=0.0)
    max_distance_m: float = param(1.5, "no wall force beyond this distance", unit="m", gt=0.0)
    towards_wall: bool = param(True, "True: attraction towards the wall; False: repulsion")


class WindConfig(Section):
    """Outdoor wind (only where ``Proximity.outdoor`` is true): steady vector plus gusts made of a seeded
    sum of sinusoids whose amplitudes follow a first-order (Dryden-like) spectrum with corner
    ``gust_corner_hz``. The wind acts through the airframe's drag model (rotor and quadratic drag)."""

    enabled: bool = param(True, "apply wind outdoors")
    mean_ned_m_s: tuple[float, float, float] = param((1.5, 0.5, 0.0), "steady wind velocity (air moving towards)",
                                                     unit="m/s")
    gust_std_m_s: float = param(0.5, "standard deviation of each horizontal gust component", unit="m/s", ge=0.0)
    gust_vertical_ratio: float = param(0.5, "vertical gust std as a fraction of the horizontal", ge=0.0)
    gust_corner_hz: float = param(0.2, "corner frequency of the gust spectrum", unit="Hz", gt=0.0)
    gust_components: int = param(12, "sinusoids per axis", ge=1, le=200)
    gust_f_min_hz: float = param(0.02, "lowest gust frequency", unit="Hz", gt=0.0)
    gust_f_max_hz: float = param(3.0, "highest gust frequency", unit="Hz", gt=0.0)

    @model_validator(mode="after")
    def _band(self) -> "WindConfig":
        if self.gust_f_max_hz <= self.gust_f_min_hz:
            raise ValueError(f"gust_f_max_hz ({self.gust_f_max_hz}) must exceed gust_f_min_hz ({self.gust_f_min_hz})")
        return self


class PushConfig(Section):
    """A constant external force (e.g. a steady 1 N lateral push to exercise the disturbance KF)."""

    enabled: bool = param(False, "apply the constant push")
    force_ned_n: tuple[float, float, float] = param((1.0, 0.0, 0.0), "force in the world frame", unit="N")
    start_s: float = param(0.0, "simulated time the push starts", unit="s", ge=0.0)
    end_s: float = param(1e9, "simulated time the push ends (default: never)", unit="s", ge=0.0)

    @model_validator(mode="after")
    def _window(self) -> "PushConfig":
        if self.end_s < self.start_s:
            raise ValueError(f"end_s ({self.end_s}) is before start_s ({self.start_s})")
        return self


class AeroConfig(Section):
    """Aerodynamic effects of the paper's Sect. III-D, each switchable; ``enabled`` switches all."""

    enabled: bool = param(True, "apply any aerodynamic proximity/wind/push effect")
    ground: GroundEffectConfig = Field(default_factory=GroundEffectConfig)
    ceiling: CeilingEffectConfig = Field(default_factory=CeilingEffectConfig)
    wall: WallEffectConfig = Field(default_factory=WallEffectConfig)
    wind: WindConfig = Field(default_factory=WindConfig)
    push: PushConfig = Field(default_factory=PushConfig)


class CollisionConfig(Section):
    """The vehicle's collision envelope (a cylinder around the centre of mass) and landing limits."""

    radius_m: float = param(0.33, "horizontal radius: arm + propeller radius", unit="m", gt=0.0)
    bottom_m: float = param(0.10, "depth of the gear below the centre of mass", unit="m", ge=0.0)
    top_m: float = param(0.08, "height of the airframe top above the centre of mass", unit="m", ge=0.0)
    contact_tolerance_m: float = param(0.02, "a surface this close to the envelope counts as touching", unit="m",
                                       ge=0.0)
    max_landing_speed_m_s: float = param(1.0, "floor contact faster than this (downwards) is a crash", unit="m/s",
                                         gt=0.0)
    max_landing_tilt_deg: float = param(15.0, "floor contact tilted more than this is a crash", unit="deg",
                                        gt=0.0, le=90.0)
    # contact response (``vehicle/contact.py``): walls, ceilings and obstacles push back
    restitution: float = param(0.3, "fraction of the approach speed the vehicle bounces back with from a wall, "
                               "ceiling or obstacle (0: sticks, 1: elastic)", ge=0.0, le=1.0)
    wall_friction: float = param(0.5, "Coulomb friction coefficient of an impact: the tangential speed lost is at "
                                 "most this times the normal speed change", ge=0.0, le=5.0)
    crash_speed_m_s: float = param(1.5, "an impact faster than this (approach speed, any surface) crashes the "
                                   "vehicle: motors stop, it falls to the floor and the firmware is told",
                                   unit="m/s", gt=0.0)
    crash_stops_motors: bool = param(True, "a crash stops the motors for the rest of the run (broken propellers)")


class VehicleConfig(Section):
    """Everything of ``autopilot_sim/vehicle`` in the simulator's configuration tree."""

    airframe: QuadrotorParams = Field(default_factory=QuadrotorParams)
    aero: AeroConfig = Field(default_factory=AeroConfig)
    collision: CollisionConfig = Field(default_factory=CollisionConfig)
