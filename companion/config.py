"""The companion's configuration tree (``floorhop companion --config FILE``).

Sections: the laser head (it must describe the same physical head as the simulator's
``sensors.laser``: 1081 beams from -135 deg in 0.25 deg steps, 20 beams on the down mirror and 20
on the up mirror), scan matching (ICP), laser odometry, altitude filter, EKF 1, the pipeline's
rates, the MAVLink link to the autopilot, the Zenoh bus and lockstep. Load with
``floorhop.config.load_config(CompanionConfig, path, overrides)``.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from companion.altitude_guard import AltitudeGuardConfig
from companion.estimation.altitude_kf import AltitudeConfig
from companion.estimation.icp import IcpConfig
from companion.estimation.laser_odometry import LaserOdometryConfig
from companion.estimation.pose_ekf import PoseEkfConfig
from companion.estimation.visual_velocity import VisualVelocityConfig
from companion.slam.online_slam import SlamConfig
from companion.slam.passage_map import PassageConfig
from companion.planning.planning_config import PlanningConfig
from floorhop.config import Section, param
from floorhop.laser_head import LaserHead


class LaserHeadConfig(Section):
    """The laser and its mirrors (paper Sect. II); defaults equal the simulator's ``sensors.laser``."""

    beams: int = param(1081, "beams per scan", "", ge=3, le=4000)
    angle_min_deg: float = param(-135.0, "angle of the first beam (ROS LaserScan, CCW, 0 forward)", "deg", ge=-180.0, le=0.0)
    angle_increment_deg: float = param(0.25, "angle between beams", "deg", ge=0.01, le=5.0)
    mirror_down_beams: int = param(20, "beams at angle_min deflected straight down", "", ge=0, le=200)
    mirror_up_beams: int = param(20, "beams at angle_max deflected straight up", "", ge=0, le=200)
    mirror_distance_m: float = param(0.0, "laser centre to mirror distance (included in the reported range)", "m", ge=0.0, le=0.5)
    offset_frd_m: tuple[float, float, float] = param((0.0, 0.0, 0.0), "laser centre in the body frame (FRD)", "m")
    mount_rpy_deg: tuple[float, float, float] = param((0.0, 0.0, 0.0), "laser orientation relative to the body (ZYX)", "deg")
    range_min_m: float = param(0.1, "shorter ranges are invalid", "m", ge=0.0)
    range_max_m: float = param(30.0, "ranges at or beyond this are invalid", "m", ge=0.5)
    time_increment_s: float = param(0.025 / 1440, "time between beams when a scan does not say (UTM-30LX: 25 ms / 1440)", "s", ge=0.0, le=0.01)
    floor_margin_m: float = param(0.15, "a horizontal beam ending this close to the floor/ceiling plane hit it (dropped)", "m", ge=0.0, le=1.0)

    def head(self) -> LaserHead:
        return LaserHead(
            beams=self.beams, angle_min_rad=math.radians(self.angle_min_deg),
            angle_increment_rad=math.radians(self.angle_increment_deg), mirror_down=self.mirror_down_beams,
            mirror_up=self.mirror_up_beams, mirror_distance_m=self.mirror_distance_m,
            offset_frd_m=tuple(self.offset_frd_m), mount_rpy_rad=tuple(math.radians(a) for a in self.mount_rpy_deg),
        )


class PipelineConfig(Section):
    """What the pipeline runs and how often (data time)."""

    start_north_m: float = param(0.0, "where the vehicle starts in the map frame, north (the operator's known take-off spot; 0: the frame starts at the vehicle)", "m", ge=-1e5, le=1e5)
    start_east_m: float = param(0.0, "where the vehicle starts in the map frame, east", "m", ge=-1e5, le=1e5)
    start_yaw_deg: float | None = param(None, "the vehicle's heading at the start in the map frame (unset: the autopilot's ATTITUDE yaw, i.e. the magnetometer)", "deg", ge=-360.0, le=360.0)
    max_scan_rate_hz: float = param(40.0, "scans matched per second at most (others are skipped and acknowledged)", "Hz", ge=1.0, le=200.0)
    odometry_min_rate_hz: float = param(30.0, "below this output rate the pose is extrapolated between scans", "Hz", ge=0.0, le=200.0)
    obstacle_rate_hz: float = param(20.0, "OBSTACLE_DISTANCE rate", "Hz", ge=0.0, le=100.0)
    status_rate_hz: float = param(1.0, "status/telemetry rate", "Hz", ge=0.0, le=50.0)
    require_attitude: bool = param(True, "wait for roll/pitch before matching scans (off: a level laser, e.g. planar datasets)")
    attitude_extrapolation_s: float = param(0.012, "a scan is matched once attitude reaches its sweep end minus this", "s", ge=0.0, le=0.2)
    attitude_history_s: float = param(10.0, "attitude and gyro history kept for lookups", "s", ge=0.5, le=120.0)
    yaw_source: Literal["gyro", "attitude"] = param("gyro", "rotation prior between scans: integrated gyro yaw rate or the autopilot's attitude yaw")
    obstacle_sectors: int = param(72, "OBSTACLE_DISTANCE sectors (72 x 5 deg)", "", ge=1, le=72)
    obstacle_max_m: float = param(30.0, "OBSTACLE_DISTANCE max_distance", "m", ge=0.5, le=600.0)


class MavlinkConfig(Section):
    """The onboard MAVLink link to the autopilot (PX4 convention: the autopilot listens on 14580)."""

    url: str = param("udpout:127.0.0.1:14580", "udpout:HOST:PORT (send to the autopilot, answer from it) or udpin:HOST:PORT (listen)")
    sysid: int = param(1, "our system id (the vehicle's)", "", ge=1, le=255)
    compid: int = param(191, "our component id (MAV_COMP_ID_ONBOARD_COMPUTER)", "", ge=1, le=255)
    target_sysid: int = param(1, "the autopilot's system id", "", ge=1, le=255)
    target_compid: int = param(1, "the autopilot's component id", "", ge=1, le=255)
    heartbeat_hz: float = param(1.0, "HEARTBEAT rate", "Hz", ge=0.1, le=10.0)
    timesync_hz: float = param(10.0, "TIMESYNC request rate", "Hz", ge=0.0, le=100.0)
    attitude_hz: float = param(100.0, "ATTITUDE rate requested with MAV_CMD_SET_MESSAGE_INTERVAL", "Hz", ge=1.0, le=500.0)
    imu_hz: float = param(100.0, "HIGHRES_IMU rate requested", "Hz", ge=1.0, le=500.0)
    baro_hz: float = param(20.0, "SCALED_PRESSURE rate requested", "Hz", ge=1.0, le=200.0)
    local_position_hz: float = param(10.0, "LOCAL_POSITION_NED rate requested (information only)", "Hz", ge=0.0, le=100.0)
    interval_retry_s: float = param(1.0, "resend an unacknowledged SET_MESSAGE_INTERVAL after this", "s", ge=0.1)
    interval_max_tries: int = param(10, "give up on SET_MESSAGE_INTERVAL after this many tries", "", ge=1)
    laser_stamp_clock: Literal["autopilot", "companion"] = param(
        "autopilot", "clock of the laser stamps: autopilot (SITL: the simulator stamps with simulated time, the autopilot's clock) or companion (a driver on this computer; mapped with TIMESYNC)")


class TimesyncConfig(Section):
    """TIMESYNC offset filter (as PX4's ``Timesync.cpp``)."""

    max_rtt_ms: float = param(10.0, "samples with a longer round trip are ignored", "ms", ge=0.1)
    max_deviation_ms: float = param(100.0, "a converged filter counts samples this far off as outliers", "ms", ge=0.1)
    max_consecutive_outliers: int = param(5, "this many outliers in a row reset the filter", "", ge=1)
    convergence_window: int = param(500, "samples over which the gains fall from initial to final", "", ge=1)
    alpha_initial: float = param(0.05, "offset gain at the start", "", ge=0.0, le=1.0)
    alpha_final: float = param(0.003, "offset gain once converged", "", ge=0.0, le=1.0)
    beta_initial: float = param(0.05, "skew gain at the start", "", ge=0.0, le=1.0)
    beta_final: float = param(0.003, "skew gain once converged", "", ge=0.0, le=1.0)


class ZenohConfig(Section):
    """Joining the Zenoh bus (see ``floorhop/bus.py``)."""

    mode: Literal["peer", "client"] = param("peer", "Zenoh mode")
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"], description="endpoints to connect to")
    vehicle: str = param("mav1", "vehicle name: keys floorhop/<vehicle>/...", pattern=r"^[A-Za-z0-9_\-]+$")
    zenoh_config_file: str = param("", "optional Zenoh JSON5 config (TLS, auth, access control)")
    laser_queue: int = param(64, "laser frames queued before the oldest is dropped", "", ge=1)
    publish_pose: bool = param(True, "publish companion/pose (geometry_msgs/PoseStamped) as well as companion/odometry")


class LockstepConfig(Section):
    enabled: bool = param(False, "acknowledge every laser frame on lockstep/ack once consumed and its ODOMETRY sent")
    peer: str = param("companion", "our name in the simulator's lockstep")
    grace_s: float = param(0.02, "wall time a scan waits for attitude covering its sweep before it is matched anyway", "s", ge=0.0, le=1.0)


class CompanionConfig(Section):
    laser: LaserHeadConfig = Field(default_factory=LaserHeadConfig, description="laser head and mirrors")
    icp: IcpConfig = Field(default_factory=IcpConfig, description="point-to-line ICP")
    odometry: LaserOdometryConfig = Field(default_factory=LaserOdometryConfig, description="laser odometry (keyframes, motion prior)")
    altitude: AltitudeConfig = Field(default_factory=AltitudeConfig, description="altitude filter")
    visual_velocity: VisualVelocityConfig = Field(default_factory=VisualVelocityConfig, description="camera flow with the laser's depth: a velocity for the inertial velocity filter")
    altitude_guard: AltitudeGuardConfig = Field(default_factory=AltitudeGuardConfig, description="lowering the altitude (DO_REPOSITION) when the laser loses the floor")
    ekf: PoseEkfConfig = Field(default_factory=PoseEkfConfig, description="EKF 1 (odometry + SLAM corrections)")
    pipeline: PipelineConfig = Field(default_factory=PipelineConfig, description="rates and scheduling")
    mavlink: MavlinkConfig = Field(default_factory=MavlinkConfig, description="MAVLink link to the autopilot")
    timesync: TimesyncConfig = Field(default_factory=TimesyncConfig, description="TIMESYNC filter")
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig, description="Zenoh bus")
    lockstep: LockstepConfig = Field(default_factory=LockstepConfig, description="simulator lockstep")
    slam: SlamConfig = Field(default_factory=SlamConfig, description="online SLAM: map per floor, corrections into EKF 1")
    passages: PassageConfig = Field(default_factory=PassageConfig, description="passages between floors (slab holes) learnt from the mirror beams and the track, for planning across floors")
    planning: PlanningConfig = Field(default_factory=PlanningConfig, description="path planning on the map: AUTO.MISSION planner answers, offboard go-to goals")
