"""Cascaded velocity controller for the quadrotor, like AirSim's velocity API.

velocity setpoint (body heading frame) -> acceleration -> roll/pitch/thrust -> body rates -> torques ->
four rotor thrusts, evaluated at every physics step. Altitude is held at the course altitude and heading at
the integrated yaw-rate command. Scalar maths in plain Python: at 25 calls per control step this is several
times faster than numpy on 3-vectors.
"""

from __future__ import annotations

import math

import numpy as np

from monoavoid.sim.config import EnvConfig
from monoavoid.sim.scene import rotor_layout

GRAVITY = 9.81


def quat_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in radians of a unit quaternion (w, x, y, z)."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def wrap_angle(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


class VelocityController:
    """Holds the setpoint and computes rotor thrusts from the drone state each physics step."""

    def __init__(self, config: EnvConfig) -> None:
        self.cfg = config.drone
        self.altitude_m = config.course.altitude_m
        self.dt = config.physics_dt_s
        positions, spin = rotor_layout(config)
        k = self.cfg.yaw_torque_per_thrust_m
        # Rows: total thrust, roll torque (sum y_i f_i), pitch torque (-sum x_i f_i), yaw torque (sum k s_i f_i).
        mix = np.vstack([np.ones(4), positions[:, 1], -positions[:, 0], k * spin])
        self._unmix = [list(map(float, row)) for row in np.linalg.inv(mix)]
        self.inertia = (0.0067 * self.cfg.mass_kg, 0.0067 * self.cfg.mass_kg, 0.0123 * self.cfg.mass_kg)
        self.hover_thrust_per_rotor = self.cfg.mass_kg * GRAVITY / 4
        self.reset(0.0)

    def reset(self, yaw: float) -> None:
        self.forward_mps = 0.0
        self.lateral_mps = 0.0
        self.yaw_rate_rps = 0.0
        self.yaw_ref = yaw
        self.altitude_integral = 0.0

    def set_command(self, forward_mps: float, lateral_mps: float, yaw_rate_rps: float) -> None:
        """Body-frame velocity setpoint, held until the next call (10 Hz)."""
        self.forward_mps = float(forward_mps)
        self.lateral_mps = float(lateral_mps)
        self.yaw_rate_rps = float(yaw_rate_rps)

    def thrusts(self, qpos: np.ndarray, qvel: np.ndarray) -> list[float]:
        """Rotor thrust commands (N) from the free joint's qpos (7,) and qvel (6,: world linear, body angular)."""
        cfg = self.cfg
        z = float(qpos[2])
        roll, pitch, yaw = quat_to_euler(float(qpos[3]), float(qpos[4]), float(qpos[5]), float(qpos[6]))
        vx, vy, vz = float(qvel[0]), float(qvel[1]), float(qvel[2])
        p, q, r = float(qvel[3]), float(qvel[4]), float(qvel[5])

        self.yaw_ref = wrap_angle(self.yaw_ref + self.yaw_rate_rps * self.dt)
        c, s = math.cos(self.yaw_ref), math.sin(self.yaw_ref)
        # Velocity loop in the world frame.
        ax = cfg.velocity_gain * (c * self.forward_mps - s * self.lateral_mps - vx)
        ay = cfg.velocity_gain * (s * self.forward_mps + c * self.lateral_mps - vy)
        norm = math.hypot(ax, ay)
        if norm > cfg.max_horizontal_accel_mps2:
            ax, ay = ax * cfg.max_horizontal_accel_mps2 / norm, ay * cfg.max_horizontal_accel_mps2 / norm
        altitude_error = self.altitude_m - z
        self.altitude_integral = max(-1.0, min(1.0, self.altitude_integral + altitude_error * self.dt))
        az = cfg.altitude_gain * altitude_error - cfg.altitude_damping * vz + 2.0 * self.altitude_integral
        az = max(-0.6 * GRAVITY, min(0.8 * GRAVITY, az))
        # Acceleration -> attitude and collective thrust, in the current heading frame.
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_fwd = cy * ax + sy * ay
        a_lat = -sy * ax + cy * ay
        lift = GRAVITY + az
        max_tilt = math.radians(cfg.max_tilt_deg)
        pitch_ref = max(-max_tilt, min(max_tilt, math.atan2(a_fwd, lift)))
        roll_ref = max(-max_tilt, min(max_tilt, math.atan2(-a_lat * math.cos(pitch_ref), lift)))
        thrust = cfg.mass_kg * lift / max(0.3, math.cos(roll) * math.cos(pitch))
        # Attitude -> body rates -> angular accelerations -> torques.
        p_ref = cfg.attitude_gain * (roll_ref - roll)
        q_ref = cfg.attitude_gain * (pitch_ref - pitch)
        r_ref = cfg.yaw_gain * wrap_angle(self.yaw_ref - yaw) + self.yaw_rate_rps
        ix, iy, iz = self.inertia
        tau = (
            thrust,
            ix * cfg.rate_gain * (p_ref - p),
            iy * cfg.rate_gain * (q_ref - q),
            iz * cfg.rate_gain * (r_ref - r),
        )
        limit = cfg.max_thrust_per_rotor_n
        return [max(0.0, min(limit, sum(row[j] * tau[j] for j in range(4)))) for row in self._unmix]
