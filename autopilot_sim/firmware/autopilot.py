"""The simulated autopilot: :class:`Autopilot` implements ``api.AutopilotApi`` for the MAVLink server
and offers :meth:`Autopilot.step` to the simulator, by composing the firmware's step objects.

Data flow and rates (PX4's, and the paper's Sect. II-D/E):

- ``on_imu`` (each IMU sample, 250 Hz in the simulator; the attitude loop needs >= 250 Hz): EKF2
  IMU buffer (``Ekf.predict_imu``) and the complementary attitude filter
  (``AttitudeEstimator.update``, with the newest magnetometer sample when one arrived).
- ``on_vision`` / ``on_baro`` / ``on_mag``: queued into EKF2 at the time they were valid.
- :meth:`step` ``(t_s)``, called by the simulator loop after delivering the samples of that
  instant, at the IMU rate or faster:
  1. every 10 ms (100 Hz, ``CONTROL_PERIOD_S``): EKF2 output (``Ekf.update``) -> its yaw into the
     attitude filter -> commander (modes, failsafes, mission, offboard) -> ``TrajectorySetpoint``
     -> position controller with the disturbance KF (``PositionController.update``) ->
     ``AttitudeSetpoint``;
  2. at each new IMU sample: attitude P loop and body-rate PID on the attitude filter's attitude
     and bias-corrected rates, then the mixer -> ``ActuatorCommand`` (PX4 quad-X order).
  Disarmed: motors 0. Armed with nothing asking to leave the ground: motors at idle
  (``IDLE_THRUST_FRAC`` of full thrust, no torque), as PX4 spools up after arming.

Parameters: the store's MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN, MPC_TILTMAX_AIR and FH_DKF_EN act on
the running position controller at once; the EKF2_* parameters configure EKF2 when the autopilot
is built (as PX4, they need a restart; a change says so in a STATUSTEXT). A fresh store's defaults
are the values of the ``ControlConfig`` / ``EkfConfig`` the autopilot is built with.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from autopilot_sim.firmware.api import CommandResult, MissionItem, Status
from autopilot_sim.firmware.attitude_control import AttitudeController, RateController
from autopilot_sim.firmware.attitude_estimator import AttitudeEstimator
from autopilot_sim.firmware.commander import Commander, heading_rad
from autopilot_sim.firmware.control_config import ControlConfig
from autopilot_sim.firmware.ekf import Ekf
from autopilot_sim.firmware.ekf_config import EkfConfig, HeightRef
from autopilot_sim.firmware.failsafe import SEV_INFO, SEV_WARNING, FailsafeMonitor
from autopilot_sim.firmware.mission import MissionStore
from autopilot_sim.firmware.mixer import Mixer
from autopilot_sim.firmware.offboard import OffboardInput, attitude_valid
from autopilot_sim.firmware.params import ParamStore, default_param_defs
from autopilot_sim.firmware.position_control import PositionController
from autopilot_sim.firmware.types import (
    ActuatorCommand, AttitudeSetpoint, BaroSample, Estimate, ImuSample, MagSample, VisionSample,
)
from autopilot_sim.vehicle.params import QuadrotorParams

log = logging.getLogger(__name__)

CONTROL_PERIOD_S = 0.01  # EKF2 output, commander, position loop: 100 Hz
IMU_TIMEOUT_S = 0.1
MAG_BARO_TIMEOUT_S = 0.5
IDLE_THRUST_FRAC = 0.05
MAX_IMU_DT_S = 0.05

# MAV_SYS_STATUS_SENSOR bits
S_GYRO, S_ACCEL, S_MAG, S_BARO = 1, 2, 4, 8
S_VISION = 128
S_RATE_CTRL, S_ATT_CTRL, S_YAW_CTRL, S_Z_CTRL, S_XY_CTRL, S_MOTORS = 1024, 2048, 4096, 8192, 16384, 32768
S_AHRS, S_PREARM, S_AVOIDANCE = 2097152, 268435456, 536870912
CONTROL_BITS = S_RATE_CTRL | S_ATT_CTRL | S_YAW_CTRL | S_Z_CTRL | S_XY_CTRL
HGT_REF = {0: HeightRef.BARO, 2: HeightRef.RANGE, 3: HeightRef.VISION}


def _apply_ekf_params(cfg: EkfConfig, p: ParamStore) -> None:
    cfg.ev_delay_ms = float(p.get("EKF2_EV_DELAY"))
    cfg.hgt_ref = HGT_REF[int(p.get("EKF2_HGT_REF"))]
    ev = int(p.get("EKF2_EV_CTRL"))
    cfg.ev_fuse_pos, cfg.ev_fuse_vel, cfg.ev_fuse_yaw = bool(ev & 1), bool(ev & 4), bool(ev & 8)
    cfg.ev_pos_noise_m = float(p.get("EKF2_EVP_NOISE"))
    cfg.ev_yaw_noise_rad = float(p.get("EKF2_EVA_NOISE"))
    cfg.ev_pos_gate = float(p.get("EKF2_EVP_GATE"))
    cfg.ev_noise_mode = int(p.get("EKF2_EV_NOISE_MD"))
    cfg.ev_vel_noise_m_s = float(p.get("EKF2_EVV_NOISE"))
    cfg.ev_vel_gate = float(p.get("EKF2_EVV_GATE"))
    cfg.ev_quality_min = int(p.get("EKF2_EV_QMIN"))
    cfg.baro_noise_m = float(p.get("EKF2_BARO_NOISE"))
    cfg.noaid_timeout_s = int(p.get("EKF2_NOAID_TOUT")) * 1e-6


class Autopilot:
    """The firmware behind ``AutopilotApi`` (for ``autopilot_sim/mavlink``) plus ``step`` (for the
    simulator). ``airframe``: the nominal airframe the controllers are built for (mass, inertia,
    rotor constants); ``control`` / ``ekf``: configuration sections; ``params``: an existing store
    (e.g. loaded with ``params_file.load_params``), else a fresh one with the configs' defaults."""

    def __init__(self, airframe: QuadrotorParams | None = None, control: ControlConfig | None = None,
                 ekf: EkfConfig | None = None, params: ParamStore | None = None):
        a = self.airframe = airframe if airframe is not None else QuadrotorParams()
        cfg = self.control_cfg = control.model_copy(deep=True) if control is not None else ControlConfig()
        ekf_cfg = self.ekf_cfg = ekf.model_copy(deep=True) if ekf is not None else EkfConfig()
        self._params = params if params is not None else ParamStore(default_param_defs(cfg.position, ekf_cfg))
        _apply_ekf_params(ekf_cfg, self._params)
        self.ekf = Ekf(ekf_cfg)
        self.att_est = AttitudeEstimator(cfg.estimator)
        self.att = AttitudeController(cfg.attitude)
        self.rate = RateController(cfg.rate, [a.inertia_xx_kg_m2, a.inertia_yy_kg_m2, a.inertia_zz_kg_m2])
        self.mixer = Mixer(a.k_f_n_s2_rad2, a.k_m_nm_s2_rad2, a.w_max_rad_s, a.arm_length_m, cfg.mixer)
        self.pos = PositionController(cfg.position, a.mass_kg, self.mixer.max_thrust_n)
        self.mission = MissionStore()
        self.offboard = OffboardInput()
        self.failsafe = FailsafeMonitor(self._params)
        self.commander = Commander(self._params, self.mission, self.offboard, self.failsafe)
        for name in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TILTMAX_AIR", "FH_DKF_EN"):
            self._on_param(name, None, self._params.get(name))
        self._params.on_change(self._on_param)

        self._imu: ImuSample | None = None
        self._baro: BaroSample | None = None
        self._mag: MagSample | None = None
        self._mag_new: MagSample | None = None
        self._vision_t_s = -math.inf
        self._q_att: np.ndarray | None = None
        self._omega = np.zeros(3)
        self._imu_dt = 0.0
        self._imu_pending = False
        self._est: Estimate | None = None
        self._t_s = 0.0
        self._next_ctrl_s = -math.inf
        self._last_ctrl_s = math.nan
        self._armed = False
        self._att_sp: AttitudeSetpoint | None = None
        self._motors = np.zeros(4)
        self._planner_cmds: list[int] = [65535] * 5
        self.counters = {"imu_rejected": 0, "setpoint_errors": 0}

    # --- simulator side -------------------------------------------------------------------------------
    def step(self, t_s: float) -> ActuatorCommand:
        """Run the loops due at ``t_s`` (see the module docstring); returns the motor commands."""
        self._t_s = float(t_s)
        if t_s >= self._next_ctrl_s - 1e-9:
            dt = CONTROL_PERIOD_S if not math.isfinite(self._last_ctrl_s) else min(max(t_s - self._last_ctrl_s, 1e-4), 0.1)
            self._last_ctrl_s = t_s
            self._next_ctrl_s = t_s + CONTROL_PERIOD_S if not math.isfinite(self._next_ctrl_s) else self._next_ctrl_s + CONTROL_PERIOD_S
            if self._next_ctrl_s <= t_s:
                self._next_ctrl_s = t_s + CONTROL_PERIOD_S
            self._control_step(t_s, dt)
        if not self._armed:
            self._motors = np.zeros(4)
        elif self._att_sp is None:
            self._motors = self.mixer.update(IDLE_THRUST_FRAC * self.mixer.max_thrust_n, np.zeros(3))
        elif self._imu_pending and self._q_att is not None:
            self._imu_pending = False
            sp = self._att_sp
            rate_sp = self.att.update(self._q_att, sp.q_d, sp.yaw_rate_ff_rad_s)
            torque = self.rate.update(self._omega, rate_sp, self._imu_dt, landed=self.commander.landed)
            self._motors = self.mixer.update(sp.thrust_n, torque)
            self.rate.set_saturation(self.mixer.saturation_positive, self.mixer.saturation_negative)
        return ActuatorCommand(self._motors.copy(), self._armed)

    def _control_step(self, t_s: float, dt: float) -> None:
        est = self._est = self.ekf.update(t_s)
        if est.yaw_valid and attitude_valid(est, t_s):
            self.att_est.set_external_yaw(heading_rad(est.q), est.t_s)
        self.commander.sensor_problem = self._sensor_problem(t_s)
        out = self.commander.update(t_s, est)
        if out.armed and not self._armed:
            self.pos.reset()
            self.rate.reset()
        self._armed = out.armed
        if not out.armed or out.setpoint is None:
            self._att_sp = None
            return
        try:
            self._att_sp = self.pos.update(est, out.setpoint, dt, landed=self.commander.landed)
        except ValueError:
            # a setpoint the controller cannot use is a firmware bug: keep the last attitude, say so
            self.counters["setpoint_errors"] += 1
            log.exception("position controller refused the setpoint %s", out.setpoint)

    def _sensor_problem(self, t_s: float) -> str:
        if self._imu is None or t_s - self._imu.t_s > IMU_TIMEOUT_S:
            return "IMU (gyro/accelerometer) not responding"
        if self.ekf_cfg.hgt_ref is HeightRef.BARO and (self._baro is None or t_s - self._baro.t_s > MAG_BARO_TIMEOUT_S):
            return "barometer not responding (EKF2_HGT_REF is baro)"
        return ""

    # --- sensors and external inputs ------------------------------------------------------------------
    def on_imu(self, s: ImuSample) -> None:
        try:
            self.ekf.predict_imu(s)
        except ValueError:
            self.counters["imu_rejected"] += 1
            log.warning("IMU sample refused at t=%s", s.t_s)
            return
        prev = self._imu
        dt = s.t_s - prev.t_s if prev is not None else 0.0
        self._imu = s
        if prev is not None and not 0.0 < dt <= MAX_IMU_DT_S:
            dt = min(max(dt, 1e-4), MAX_IMU_DT_S)
        if prev is None:
            return  # the attitude filter initialises from the next one, with a real dt
        mag, self._mag_new = self._mag_new, None
        self._q_att = self.att_est.update(s, dt, mag)
        self._omega = self.att_est.rates_rad_s(s)
        self._imu_dt = dt if not self._imu_pending else self._imu_dt + dt
        self._imu_pending = True

    def on_baro(self, s: BaroSample) -> None:
        self._baro = s
        self.ekf.fuse_baro(s)

    def on_mag(self, s: MagSample) -> None:
        self._mag = self._mag_new = s
        self.ekf.fuse_mag(s)

    def on_vision(self, s: VisionSample) -> bool:
        ok = self.ekf.fuse_vision(s)
        if ok:
            self._vision_t_s = s.t_s
        return ok

    def on_heartbeat(self, t_s: float, sysid: int, compid: int, mav_type: int) -> None:
        self.failsafe.links.on_heartbeat(t_s, sysid, compid, mav_type)

    # --- commands, offboard, mission, planner -----------------------------------------------------------
    def command(self, t_s: float, command: int, params: list[float], frame: int = 0) -> CommandResult:
        return self.commander.command(t_s, command, params, frame)

    def set_position_target_local_ned(self, t_s: float, coordinate_frame: int, type_mask: int, pos: np.ndarray,
                                      vel: np.ndarray, acc: np.ndarray, yaw: float, yaw_rate: float) -> bool:
        est = self._est if self._est is not None else self.ekf.estimate()
        ok, _ = self.offboard.submit(t_s, coordinate_frame, type_mask, pos, vel, acc, yaw, yaw_rate, est)
        return ok

    def mission_set(self, items: list[MissionItem], mission_type: int = 0) -> int:
        return self.mission.set(items, mission_type)[0]

    def mission_get(self, mission_type: int = 0) -> list[MissionItem]:
        return self.mission.get(mission_type)

    def mission_clear(self, mission_type: int = 0) -> int:
        return self.mission.clear(mission_type)

    def mission_set_current(self, seq: int) -> bool:
        return self.commander.set_mission_current(self._t_s, int(seq))

    def mission_reached(self) -> list[int]:
        out, self.commander.reached = self.commander.reached, []
        return out

    def planner_request(self, t_s: float) -> np.ndarray | None:
        r = self.commander.planner_request(t_s)
        if r is None:
            return None
        block, self._planner_cmds = r
        return block

    def planner_request_commands(self) -> list[int]:
        return list(self._planner_cmds)

    def planner_answer(self, t_s: float, waypoints: np.ndarray, valid_points: int) -> None:
        self.commander.executor.planner_answer(t_s, waypoints, valid_points)

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.commander.set_origin(lat_deg, lon_deg, alt_m)

    # --- what the server streams ---------------------------------------------------------------------
    def estimate(self) -> Estimate:
        return self._est if self._est is not None else self.ekf.estimate()

    def imu(self) -> ImuSample | None:
        return self._imu

    def baro(self) -> BaroSample | None:
        return self._baro

    def params(self) -> ParamStore:
        return self._params

    def status(self, t_s: float) -> Status:
        """A snapshot (no side effects; events come from :meth:`pop_events`)."""
        c = self.commander
        est = self.estimate()
        present, health = self._sensor_bits(t_s, est)
        enabled = present if self._armed else present & ~(CONTROL_BITS | S_MOTORS)
        origin = c.origin
        return Status(
            armed=self._armed, custom_mode=c.custom_mode, system_status=c.system_status(), landed_state=c.landed_state(),
            sensors_present=present, sensors_enabled=enabled, sensors_health=health,
            estimator_flags=self.ekf.estimator_status_flags(),
            mission_current_seq=c.mission_current_seq(), mission_total=len(self.mission.items), mission_state=c.mission_state(),
            home_ned_m=c.home_ned.copy() if c.home_ned is not None else np.zeros(3), home_valid=c.home_ned is not None,
            origin_lat_deg=origin.lat_deg if origin else math.nan, origin_lon_deg=origin.lon_deg if origin else math.nan,
            origin_alt_m=origin.alt_m if origin else math.nan, origin_valid=origin is not None,
            vision_valid=bool(est.vision_fusing),
        )

    def pop_events(self) -> list[tuple[str, int]]:
        events, self.commander.events = self.commander.events, []
        return [(text, sev) for sev, text in events]

    def _sensor_bits(self, t_s: float, est: Estimate) -> tuple[int, int]:
        present = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_VISION | CONTROL_BITS | S_MOTORS | S_AHRS | S_PREARM
        health = CONTROL_BITS | S_MOTORS
        if self._imu is not None and t_s - self._imu.t_s <= IMU_TIMEOUT_S:
            health |= S_GYRO | S_ACCEL
        if self._mag is not None and t_s - self._mag.t_s <= MAG_BARO_TIMEOUT_S:
            health |= S_MAG
        if self._baro is not None and t_s - self._baro.t_s <= MAG_BARO_TIMEOUT_S:
            health |= S_BARO
        if est.vision_fusing:
            health |= S_VISION
        if attitude_valid(est, t_s):
            health |= S_AHRS
        if self._armed or not self.commander.arming_problem(t_s):
            health |= S_PREARM
        if int(self._params.get("COM_OBS_AVOID")) == 1 and self.failsafe.links.companion_t_s is not None:
            present |= S_AVOIDANCE
            if self.failsafe.companion_present(t_s):
                health |= S_AVOIDANCE
        return present, health

    # --- parameters ----------------------------------------------------------------------------------
    def _on_param(self, name: str, old, new) -> None:
        pc = self.pos.cfg
        if name == "MPC_XY_VEL_MAX":
            pc.vel_xy_max_m_s = float(new)
        elif name == "MPC_Z_VEL_MAX_UP":
            pc.vel_up_max_m_s = float(new)
        elif name == "MPC_Z_VEL_MAX_DN":
            pc.vel_down_max_m_s = float(new)
        elif name == "MPC_TILTMAX_AIR":
            pc.tilt_max_rad = math.radians(float(new))
        elif name == "FH_DKF_EN":
            self.pos.compensation_enabled = bool(new)
            if old is not None:
                self.commander.event(f"Disturbance filter {'on' if new else 'off'}", SEV_INFO)
        elif name.startswith("EKF2_") and old is not None:
            self.commander.event(f"{name} changed: takes effect after a restart", SEV_WARNING)
