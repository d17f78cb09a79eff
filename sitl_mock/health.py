"""What each flavour says about its health: SYS_STATUS sensor bits (with the pre-arm bit) and
the estimator's solution flags, as the real autopilots compute them.

PX4 (``mavlink/streams/SYS_STATUS.hpp``): every bit comes from commander's health report. For
each health component, ``present`` if the component exists, ``health`` unless an arming check
or health check reports an error or warning for it, ``enabled`` if present or unhealthy
("required but missing"). So a component that is absent and not missing (RC receiver in SITL,
differential pressure) reads present 0, enabled 0, health 1. The components mapped: battery,
motors/ESCs, accel, gyro, magnetometer, GPS, RC receiver, attitude estimate (ATTITUDE
STABILIZATION and AHRS), local position estimate (XY POSITION CONTROL), logging, absolute and
differential pressure; PX4 reports no rate/attitude/altitude controller bits and no geofence
bit. MAV_SYS_STATUS_PREARM_CHECK is set in ``health`` only, when arming is possible in the
current navigation state (``can_arm_mode_flags``), never in ``present``/``enabled``.

PX4 EKF2 (``ekf_helper.cpp`` ``get_ekf_soln_status``): ESTIMATOR_CONST_POS_MODE (128) =
fake_pos || valid_fake_pos || vehicle_at_rest. ``vehicle_at_rest`` comes from the land
detector: landed and no movement for 1 s (``LandDetector``: at rest from boot). So a healthy
PX4 on the ground with GNSS in use reports 128 with every position flag; in the air it clears.

ArduPilot (``GCS.cpp`` ``update_sensor_status_flags`` and the vehicle's additions): the usual
sensors and controllers present/enabled/healthy; motor outputs present and healthy, enabled
unless a safety switch is disarmed (none in SITL); geofence present/enabled while a fence is
on, healthy unless breached; PREARM_CHECK present, enabled (ARMING_CHECK non-zero) and healthy
while armed or while the periodic pre-arm checks pass (``AP_Notify::flags.pre_arm_check``: the
position estimate, battery and fence; not the flight mode, which is an arming check).
"""

from __future__ import annotations

from typing import Any

# MAV_SYS_STATUS_SENSOR bits
GYRO, ACCEL, MAG, BARO, DIFF_PRESSURE, GPS = 1, 2, 4, 8, 16, 32
RATE, ATT, YAW, ALT, XY, MOTORS = 1024, 2048, 4096, 8192, 16384, 32768
RC = 1 << 16
GEOFENCE, AHRS, LOGGING, BATTERY, PREARM = 1 << 20, 1 << 21, 1 << 24, 1 << 25, 1 << 28

#: ESTIMATOR_STATUS_FLAGS
EST_ATTITUDE, EST_VEL_HORIZ, EST_VEL_VERT, EST_POS_REL, EST_POS_ABS = 1, 2, 4, 8, 16
EST_VERT_ABS, EST_AGL, EST_CONST_POS, EST_PRED_REL, EST_PRED_ABS = 32, 64, 128, 256, 512
AT_REST_AFTER_S = 1.0  # PX4 LandDetector: no movement for 1 s


def px4_estimator_flags(ap: Any) -> int:
    """PX4 EKF2's ESTIMATOR_STATUS flags of the mock's estimate."""
    if not ap.ready or ap.estimate_bad:
        # no GNSS fusion (or it was rejected): fake position, constant-position mode
        return EST_ATTITUDE | EST_VEL_VERT | EST_VERT_ABS | EST_CONST_POS
    flags = (EST_ATTITUDE | EST_VEL_HORIZ | EST_VEL_VERT | EST_POS_REL | EST_POS_ABS
             | EST_VERT_ABS | EST_AGL | EST_PRED_REL | EST_PRED_ABS)
    if ap.at_rest():
        flags |= EST_CONST_POS
    return flags


def _component(bits: tuple[int, int, int], sensor: int, present: bool,
               healthy: bool) -> tuple[int, int, int]:
    """PX4 ``fillOutComponent``: present, health unless failing, enabled if present or not
    healthy."""
    p, e, h = bits
    if present:
        p |= sensor
    if healthy:
        h |= sensor
    if present or not healthy:
        e |= sensor
    return p, e, h


def px4_sys_status(ap: Any) -> tuple[int, int, int]:
    """(present, enabled, health) of PX4's SYS_STATUS."""
    low = ap.battery_thresholds()[0]
    gps_ok = ap.ready
    pos_ok = ap.ready and not ap.estimate_bad
    bits = (0, 0, PREARM if ap.prearm_ok() else 0)
    for sensor, present, healthy in (
            (BATTERY, True, ap.battery > low), (MOTORS, True, True), (ACCEL, True, True),
            (GYRO, True, True), (MAG, True, True), (GPS, True, gps_ok), (RC, False, True),
            (ATT, True, True), (XY, True, pos_ok), (AHRS, True, True), (LOGGING, True, True),
            (BARO, True, True), (DIFF_PRESSURE, False, True)):
        bits = _component(bits, sensor, present, healthy)
    return bits


def ardupilot_sys_status(ap: Any) -> tuple[int, int, int]:
    """(present, enabled, health) of ArduCopter's SYS_STATUS."""
    sensors = GYRO | ACCEL | MAG | BARO | GPS | AHRS | BATTERY
    ctrl = RATE | ATT | YAW | ALT | XY
    fence_on = ap.fence_limits()[0]
    present = sensors | ctrl | MOTORS | PREARM | (GEOFENCE if fence_on else 0)
    enabled = sensors | ctrl | MOTORS | PREARM | (GEOFENCE if fence_on else 0)
    health = GYRO | ACCEL | MAG | BARO | RATE | ATT | YAW | ALT | MOTORS
    if not ap.estimate_bad:
        health |= AHRS
    if ap.ready and not ap.estimate_bad:
        health |= GPS | XY
    if not ap.fence_breaches:
        health |= GEOFENCE
    if ap.battery > ap.battery_thresholds()[0]:
        health |= BATTERY
    if ap.armed or ap.prearm_ok():
        health |= PREARM
    return present, enabled, health
