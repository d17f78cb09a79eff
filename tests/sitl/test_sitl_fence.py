"""Geofence on the vehicle (issue 10 §4, contract K3): the mission protocol for
MAV_MISSION_TYPE_FENCE (upload, download, clear, retries, timeouts, errors), the fence
parameters of each flavour and each flavour's breach action."""

from __future__ import annotations

import math

import pytest
from sitl_gcs import InProcessSim, M

from sitl_mock.geo import MapProjection

HOME = (47.397742, 8.545594, 488.0)
FENCE = M.MAV_MISSION_TYPE_FENCE
INCL = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
ACCEPTED = M.MAV_MISSION_ACCEPTED


def box_items(sim: InProcessSim, half: float = 10.0, frame=M.MAV_FRAME_GLOBAL,
              count: int | None = None, command: int = INCL) -> list:
    """An inclusion polygon of the square |north|, |east| <= half around home (K3)."""
    proj = MapProjection(*HOME)
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    n = len(corners) if count is None else count
    items = []
    for seq, (x, y) in enumerate(corners):
        lat, lon = proj.reproject(x, y)
        items.append(sim.tx.mission_item_int_encode(
            1, 1, seq, frame, command, 0, 1, float(n), 0, 0, 0, int(round(lat * 1e7)),
            int(round(lon * 1e7)), 0.0, FENCE))
    return items


def upload(sim: InProcessSim, items: list, mission_type: int = FENCE) -> int | None:
    """Run the upload handshake; the MISSION_ACK result (None: no ack)."""
    acks = len(sim.history["MISSION_ACK"])
    reqs = len(sim.history["MISSION_REQUEST_INT"])
    sim.send(sim.tx.mission_count_encode(1, 1, len(items), mission_type))
    for _ in range(len(items) + 2):
        new = sim.history["MISSION_REQUEST_INT"][reqs:]
        if not new:
            break
        reqs += len(new)
        sim.send(items[new[-1][1].seq])
    got = sim.history["MISSION_ACK"][acks:]
    return got[-1][1].type if got else None


def download(sim: InProcessSim, mission_type: int = FENCE) -> list:
    n = len(sim.history["MISSION_COUNT"])
    sim.send(sim.tx.mission_request_list_encode(1, 1, mission_type))
    count = sim.history["MISSION_COUNT"][n:][-1][1].count
    items = []
    for seq in range(count):
        k = len(sim.history["MISSION_ITEM_INT"])
        sim.send(sim.tx.mission_request_int_encode(1, 1, seq, mission_type))
        items.append(sim.history["MISSION_ITEM_INT"][k:][-1][1])
    sim.send(sim.tx.mission_ack_encode(1, 1, ACCEPTED, mission_type))
    return items


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_fence_upload_download_clear(autopilot):
    sim = InProcessSim(autopilot)
    sim.run(1.2)
    items = box_items(sim)
    assert upload(sim, items) == ACCEPTED
    back = download(sim)
    assert [(b.seq, b.command, b.x, b.y, b.param1, b.mission_type) for b in back] == \
        [(i.seq, i.command, i.x, i.y, i.param1, i.mission_type) for i in items]
    assert len(sim.ap.fence.polygons) == 1
    n = len(sim.history["MISSION_ACK"])
    sim.send(sim.tx.mission_clear_all_encode(1, 1, FENCE))
    assert sim.history["MISSION_ACK"][n:][-1][1].type == ACCEPTED
    assert download(sim) == [] and sim.ap.fence.empty
    # the other lists are separate
    assert upload(sim, items) == ACCEPTED
    n = len(sim.history["MISSION_COUNT"])
    sim.send(sim.tx.mission_request_list_encode(1, 1, M.MAV_MISSION_TYPE_MISSION))
    assert sim.history["MISSION_COUNT"][n:][-1][1].count == 0


@pytest.mark.parametrize("autopilot, bad_polygon", [
    ("px4", M.MAV_MISSION_INVALID_PARAM1), ("ardupilot", M.MAV_MISSION_INVALID)])
def test_fence_upload_errors(autopilot, bad_polygon):
    sim = InProcessSim(autopilot)
    sim.run(1.2)
    # a polygon announcing 5 vertices but carrying 4
    assert upload(sim, box_items(sim, count=5)[:4]) == bad_polygon
    assert sim.ap.fence.empty
    # an unsupported command and an unsupported frame
    assert upload(sim, box_items(sim, command=M.MAV_CMD_NAV_WAYPOINT)) == \
        M.MAV_MISSION_UNSUPPORTED
    assert upload(sim, box_items(sim, frame=M.MAV_FRAME_LOCAL_NED)) == \
        M.MAV_MISSION_UNSUPPORTED_FRAME
    # a wrong sequence number: ArduPilot answers INVALID_SEQUENCE (MissionItemProtocol::
    # handle_mission_item), PX4 ignores it ("Item sequence not expected, ignore item"); the
    # upload goes on either way
    items = box_items(sim)
    n = len(sim.history["MISSION_ACK"])
    sim.send(sim.tx.mission_count_encode(1, 1, 4, FENCE))
    sim.send(items[2])
    if autopilot == "ardupilot":
        assert sim.history["MISSION_ACK"][n:][-1][1].type == M.MAV_MISSION_INVALID_SEQUENCE
    else:
        assert sim.history["MISSION_ACK"][n:] == []
    # another system may not upload meanwhile (PX4: MAV_MISSION_ERROR, ArduPilot: DENIED)
    other = M.MAVLink(None, srcSystem=77, srcComponent=190)
    n = len(sim.history["MISSION_ACK"])
    sim.send_raw(other.mission_count_encode(1, 1, 4, FENCE).pack(other))
    ack = sim.history["MISSION_ACK"][n:][-1][1]
    assert ack.type == (M.MAV_MISSION_ERROR if autopilot == "px4" else M.MAV_MISSION_DENIED)
    assert ack.target_system == 77
    for it in items:
        sim.send(it)
    assert sim.history["MISSION_ACK"][-1][1].type == ACCEPTED


@pytest.mark.parametrize("autopilot, retry, timeout", [("px4", 0.25, 5.0),
                                                      ("ardupilot", 1.0, 8.0)])
def test_fence_upload_retries_and_times_out(autopilot, retry, timeout):
    sim = InProcessSim(autopilot)
    sim.run(1.2)
    n_req = len(sim.history["MISSION_REQUEST_INT"])
    n_ack = len(sim.history["MISSION_ACK"])
    sim.send(sim.tx.mission_count_encode(1, 1, 4, FENCE))
    t0 = sim.t
    sim.run(retry * 3 + 0.01)
    reqs = sim.history["MISSION_REQUEST_INT"][n_req:]
    assert len(reqs) == 4 and all(m.seq == 0 for _, m in reqs)  # first + 3 retries
    assert reqs[1][0] - t0 == pytest.approx(retry, abs=0.01)
    sim.run(timeout)
    if autopilot == "px4":
        assert "Operation timeout" in sim.statustexts
        assert len(sim.history["MISSION_ACK"]) == n_ack
    else:
        ack = sim.history["MISSION_ACK"][-1]
        assert ack[1].type == M.MAV_MISSION_OPERATION_CANCELLED
        assert ack[0] - t0 == pytest.approx(timeout, abs=0.05)
    assert sim.ap.mission.upload is None


def _acks(sim: InProcessSim, since: int) -> list[int]:
    return [m.type for _, m in sim.history["MISSION_ACK"][since:]]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_repeated_items_after_the_upload(autopilot):
    """What a slow link's late repeats get once the upload is through: PX4 acknowledges its
    last item again (the ack may have been lost) and answers an earlier one MAV_MISSION_ERROR
    ("IGN MISSION_ITEM: No transfer"); ArduPilot answers any item MAV_MISSION_ERROR (GCS_Common
    ``handle_mission_item``: no upload receiving)."""
    sim = InProcessSim(autopilot)
    sim.run(1.2)
    items = box_items(sim)
    assert upload(sim, items) == ACCEPTED
    n = len(sim.history["MISSION_ACK"])
    sim.send(items[3])
    sim.send(items[1])
    if autopilot == "px4":
        assert _acks(sim, n) == [ACCEPTED, M.MAV_MISSION_ERROR]
        assert "IGN MISSION_ITEM: No transfer" in sim.statustexts
    else:
        assert _acks(sim, n) == [M.MAV_MISSION_ERROR, M.MAV_MISSION_ERROR]
    assert len(sim.ap.fence.polygons) == 1  # the fence stays


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_repeated_item_during_the_upload(autopilot):
    """A repeat of the item just stored (our request crossed it): PX4 ignores it, ArduPilot
    answers MAV_MISSION_INVALID_SEQUENCE; both go on asking for the next item."""
    sim = InProcessSim(autopilot)
    sim.run(1.2)
    items = box_items(sim)
    n, r = len(sim.history["MISSION_ACK"]), len(sim.history["MISSION_REQUEST_INT"])
    sim.send(sim.tx.mission_count_encode(1, 1, 4, FENCE))
    sim.send(items[0])
    sim.send(items[0])
    assert _acks(sim, n) == ([] if autopilot == "px4" else [M.MAV_MISSION_INVALID_SEQUENCE])
    assert [m.seq for _, m in sim.history["MISSION_REQUEST_INT"][r:]] == [0, 1]
    for it in items[1:]:
        sim.send(it)
    assert _acks(sim, n)[-1] == ACCEPTED and len(sim.ap.fence.polygons) == 1


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_download_request_during_an_upload(autopilot):
    """MISSION_REQUEST_LIST while an upload runs: PX4 ignores it with a STATUSTEXT, no ack
    (``handle_mission_request_list``: "already active"); ArduPilot: MAV_MISSION_DENIED."""
    sim = InProcessSim(autopilot)
    sim.run(1.2)
    n, c = len(sim.history["MISSION_ACK"]), len(sim.history["MISSION_COUNT"])
    sim.send(sim.tx.mission_count_encode(1, 1, 4, FENCE))
    sim.send(sim.tx.mission_request_list_encode(1, 1, FENCE))
    assert len(sim.history["MISSION_COUNT"]) == c
    if autopilot == "px4":
        assert _acks(sim, n) == []
        assert "Mission download request ignored, already active" in sim.statustexts
    else:
        assert _acks(sim, n) == [M.MAV_MISSION_DENIED]


def test_px4_download_state():
    """PX4's SENDLIST: item requests only after MISSION_REQUEST_LIST, the next item or the one
    before it again; an item or a count meanwhile is MAV_MISSION_ERROR ("Busy"); our ack
    ends it, or the 5 s protocol timeout."""
    sim = InProcessSim("px4")
    sim.run(1.2)
    items = box_items(sim)
    assert upload(sim, items) == ACCEPTED
    k = len(sim.history["MISSION_ITEM_INT"])
    sim.send(sim.tx.mission_request_int_encode(1, 1, 0, FENCE))  # no REQUEST_LIST first
    assert len(sim.history["MISSION_ITEM_INT"]) == k  # silently ignored
    sim.send(sim.tx.mission_request_list_encode(1, 1, FENCE))
    for seq in (0, 0, 1):  # the next one, or the one before again
        sim.send(sim.tx.mission_request_int_encode(1, 1, seq, FENCE))
    assert [m.seq for _, m in sim.history["MISSION_ITEM_INT"][k:]] == [0, 0, 1]
    n = len(sim.history["MISSION_ACK"])
    sim.send(items[3])  # a late item of the upload: busy
    sim.send(sim.tx.mission_count_encode(1, 1, 4, FENCE))  # an upload: busy
    assert _acks(sim, n) == [M.MAV_MISSION_ERROR, M.MAV_MISSION_ERROR]
    assert "IGN MISSION_ITEM: Busy" in sim.statustexts
    sim.send(sim.tx.mission_ack_encode(1, 1, ACCEPTED, FENCE))  # our ack: idle again
    assert sim.ap.mission.download is None
    assert upload(sim, items) == ACCEPTED
    # an unexpected request ends the download with MAV_MISSION_ERROR
    sim.send(sim.tx.mission_request_list_encode(1, 1, FENCE))
    n = len(sim.history["MISSION_ACK"])
    sim.send(sim.tx.mission_request_int_encode(1, 1, 2, FENCE))
    assert _acks(sim, n) == [M.MAV_MISSION_ERROR] and sim.ap.mission.download is None
    # a download whose ack never comes is dropped after 5 s
    sim.send(sim.tx.mission_request_list_encode(1, 1, FENCE))
    assert sim.ap.mission.download is not None
    sim.run(5.2)
    assert sim.ap.mission.download is None and "Operation timeout" in sim.statustexts


def _fly_px4_out(sim: InProcessSim, setpoint, seconds: float = 25.0):
    """Hover at 5 m in offboard, then stream ``setpoint(t)`` (t from its start)."""
    sim.takeoff_px4(alt=5.0)
    sim.offboard_px4(0.0, 0.0, -5.0)
    sim.run(3.0)
    t0 = sim.t
    sim.stream = lambda: setpoint(sim.t - t0)
    track = []
    sim.run(seconds, lambda: track.append((sim.mode(), sim.ap.estimated_position_ned()))
            and False)
    return track


def test_px4_breach_holds_at_the_fence():
    """GF_ACTION 2 (PX4's default): crossing the inclusion polygon switches to Hold; the
    vehicle brakes to a stop just beyond the fence, in every mode (Offboard included)."""
    sim = InProcessSim()
    sim.run(1.2)
    assert upload(sim, box_items(sim, 10.0)) == ACCEPTED
    # a wrong plan leaving the workspace at 2 m/s
    track = _fly_px4_out(sim, lambda t: sim.setpoint(min(2.0 * t, 30.0), 0.0, -5.0))
    modes = [m for m, _ in track]
    assert "HOLD" in modes
    first_hold = modes.index("HOLD")
    x_at_breach = track[first_hold][1][0]
    assert 10.0 <= x_at_breach <= 10.6
    assert sim.mode() == "HOLD" and not sim.ap.landed
    x_end = sim.ap.estimated_position_ned()[0]
    assert 10.0 < x_end < 12.0  # stopped at the fence, not at the 30 m setpoint
    assert max(p[0] for _, p in track) < 12.5
    assert "Failsafe activated" in sim.statustexts
    sim.run(1.05)
    assert sim.latest["HEARTBEAT"].custom_mode == (4 << 16) | (3 << 24)
    assert sim.latest["SYS_STATUS"].onboard_control_sensors_health & \
        M.MAV_SYS_STATUS_GEOFENCE == 0


@pytest.mark.parametrize("action, mode", [(5, "LAND"), (3, "RTL")])
def test_px4_breach_action_land_or_return(action, mode):
    sim = InProcessSim(params={"GF_ACTION": action, "RTL_RETURN_ALT": 8.0})
    sim.run(1.2)
    assert upload(sim, box_items(sim, 10.0)) == ACCEPTED
    track = _fly_px4_out(sim, lambda t: sim.setpoint(min(2.0 * t, 30.0), 0.0, -5.0),
                         seconds=40.0)
    assert mode in [m for m, _ in track]
    assert max(p[0] for _, p in track) < 12.5
    if mode == "RTL":
        assert not sim.ap.armed and math.hypot(*sim.pos()[:2]) < 0.5


def test_px4_altitude_fence_gf_max_ver_dist():
    sim = InProcessSim(params={"GF_MAX_VER_DIST": 8.0})
    sim.run(1.2)
    track = _fly_px4_out(sim, lambda t: sim.setpoint(0.0, 0.0, -5.0 - min(1.0 * t, 15.0)))
    assert "HOLD" in [m for m, _ in track]
    assert sim.mode() == "HOLD"
    assert 8.0 < -sim.ap.estimated_position_ned()[2] < 9.5


def test_px4_home_shift_moves_the_altitude_fence_and_home_position():
    """PX4 measures GF_MAX_VER_DIST from its home, which its commander moves in flight
    (HomePosition::update; the fault home_shift): home 3.5 m lower puts a vehicle hovering
    5 m up 8.5 m above it, through an 8 m ceiling; HOME_POSITION says where home is now."""
    from sitl_mock.faults import FaultEvent

    sim = InProcessSim(params={"GF_MAX_VER_DIST": 8.0})
    sim.run(1.2)
    alt0 = sim.latest["HOME_POSITION"].altitude
    track = _fly_px4_out(sim, lambda t: sim.setpoint(0.0, 0.0, -5.0), seconds=2.0)
    assert "HOLD" not in [m for m, _ in track]
    sim.ap._apply_fault(FaultEvent(0.0, "home_shift", magnitude=-3.5))
    sim.run(0.5)
    home = sim.latest["HOME_POSITION"]
    assert home.altitude - alt0 == pytest.approx(-3500, abs=2) and home.z == pytest.approx(3.5)
    assert sim.latest["GLOBAL_POSITION_INT"].relative_alt == pytest.approx(8500, abs=300)
    assert sim.mode() == "HOLD" and "Failsafe activated" in sim.statustexts


def test_px4_refuses_to_arm_outside_the_fence():
    sim = InProcessSim()
    sim.run(1.2)
    proj = MapProjection(*HOME)
    items = []
    for seq, (x, y) in enumerate([(5, 5), (15, 5), (15, 15), (5, 15)]):  # home is outside
        lat, lon = proj.reproject(x, y)
        items.append(sim.tx.mission_item_int_encode(
            1, 1, seq, M.MAV_FRAME_GLOBAL, INCL, 0, 1, 4.0, 0, 0, 0, int(round(lat * 1e7)),
            int(round(lon * 1e7)), 0.0, FENCE))
    assert upload(sim, items) == ACCEPTED
    sim.run(0.2)
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == \
        M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("outside geofence" in s for s in sim.statustexts)


def ap_guided_hover(sim: InProcessSim, alt: float = 5.0) -> None:
    sim.run(1.2)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
    assert sim.run(20, lambda: not sim.ap.guided_takeoff)
    sim.run(2.0)


AP_FENCE = {"FENCE_ENABLE": 1, "FENCE_TYPE": 5, "FENCE_ALT_MAX": 8.0}  # alt max + polygon


def test_ardupilot_rejects_a_guided_target_outside_the_fence():
    sim = InProcessSim("ardupilot", params=AP_FENCE)
    sim.run(1.0)
    assert upload(sim, box_items(sim, 10.0)) == ACCEPTED
    ap_guided_hover(sim)
    sim.send(sim.setpoint(4.0, 0.0, -5.0))  # inside: flown
    sim.run(6.0)
    assert sim.pos()[0] == pytest.approx(4.0, abs=0.1)
    sim.stream = lambda: sim.setpoint(30.0, 0.0, -5.0)  # outside: rejected
    sim.run(8.0)
    assert sim.pos()[0] == pytest.approx(4.0, abs=0.1)
    assert sim.ap.setpoints_refused > 0 and sim.mode() == "GUIDED"
    sim.stream = lambda: sim.setpoint(0.0, 0.0, -12.0)  # above FENCE_ALT_MAX: rejected
    sim.run(4.0)
    assert sim.pos()[2] == pytest.approx(-5.0, abs=0.1)


@pytest.mark.parametrize("action, mode", [(1, "RTL"), (2, "LAND"), (4, "BRAKE")])
def test_ardupilot_breach_action(action, mode):
    """A velocity target carries the vehicle across the polygon: "Polygon fence breached"
    (MAV_SEVERITY_NOTICE) and FENCE_ACTION: 1 RTL, 2 Land, 4 Brake."""
    sim = InProcessSim("ardupilot", params={**AP_FENCE, "FENCE_ACTION": action,
                                            "RTL_ALT": 600})
    sim.run(1.0)
    assert upload(sim, box_items(sim, 10.0)) == ACCEPTED
    ap_guided_hover(sim)
    sim.stream = lambda: sim.setpoint(vx=3.0, vy=0.0, vz=0.0, mask=1 | 2 | 4 | 64 | 128 | 256
                                      | 1024 | 2048)
    assert sim.run(20.0, lambda: sim.mode() != "GUIDED")
    assert sim.mode() == mode
    assert "Polygon fence breached" in sim.statustexts
    text = next(m for _, m in sim.history["STATUSTEXT"] if m.text == "Polygon fence breached")
    assert text.severity == M.MAV_SEVERITY_NOTICE
    sim.stream = None
    sim.run(30.0)
    x = sim.pos()[0]
    if mode == "RTL":
        assert not sim.ap.armed and math.hypot(*sim.pos()[:2]) < 0.5
    elif mode == "LAND":
        assert not sim.ap.armed and 10.0 < x < 13.0
    else:
        # BRAKE decelerates within BRAKE_MODE_DECEL_RATE (7.5 m/s^2) and PSC_JERK_XY
        assert sim.ap.armed and 10.0 < x < 16.0 and abs(sim.ap.quad.state.vx) < 0.05


def test_ardupilot_max_altitude_fence_and_rtl_below_it():
    sim = InProcessSim("ardupilot", params={**AP_FENCE, "RTL_ALT": 1500})
    sim.run(1.0)
    ap_guided_hover(sim)
    sim.stream = lambda: sim.setpoint(vx=0.0, vy=0.0, vz=-2.0, mask=1 | 2 | 4 | 64 | 128
                                      | 256 | 1024 | 2048)
    assert sim.run(20.0, lambda: sim.mode() != "GUIDED")
    assert sim.mode() == "RTL" and "Max Alt fence breached" in sim.statustexts
    sim.stream = None
    tops = []
    sim.run(40.0, lambda: tops.append(-sim.pos()[2]) and False)
    # RTL_ALT 15 m is capped below FENCE_ALT_MAX - FENCE_MARGIN: RTL does not climb on
    # (the 2 m of overshoot is the 2 m/s climb braked at WPNAV_ACCEL_Z 1 m/s^2)
    assert max(tops) < 10.5
    assert not sim.ap.armed


def test_ardupilot_fence_off_by_default_and_do_fence_enable():
    sim = InProcessSim("ardupilot")
    sim.run(1.0)
    assert upload(sim, box_items(sim, 3.0)) == ACCEPTED
    ap_guided_hover(sim)
    sim.send(sim.setpoint(8.0, 0.0, -5.0))  # outside, but FENCE_ENABLE is 0
    sim.run(8.0)
    assert sim.pos()[0] == pytest.approx(8.0, abs=0.15) and sim.mode() == "GUIDED"
    assert sim.command(M.MAV_CMD_DO_FENCE_ENABLE, 1) == M.MAV_RESULT_ACCEPTED
    assert sim.run(1.0, lambda: sim.mode() == "RTL")


def test_ardupilot_breach_is_on_the_vehicle_not_on_its_target():
    """ArduCopter (``AC_Fence::check_fence_polygon``): the polygon breach is the vehicle's own
    position outside the polygon, with no FENCE_MARGIN (the margin is for the circle and
    altitude fences and margin notices); a GUIDED position target outside the fence is refused
    (``ModeGuided::set_destination_posvelaccel`` → ``check_destination_within_fence``, false)
    and the last accepted target is carried on with its velocity (``posvelaccel_control_run``:
    the position target advanced by the velocity target until GUIDED_POSVEL_TIMEOUT), so the
    vehicle reaches the fence itself and breaches there: "Polygon fence breached", BRAKE.
    BRAKE (``ModeBrake``: ``input_vel_accel_xy(0)`` at BRAKE_MODE_DECEL_RATE 7.5 m/s² and
    PSC_JERK_XY 5 m/s³) decays the velocity with the time constant 7.5 / 5 = 1.5 s of
    ``shape_vel_accel`` (KPa = jerk / accel): from 0.9 m/s it stops ~1.4 m on and holds."""
    sim = InProcessSim("ardupilot", params={**AP_FENCE, "FENCE_ACTION": 4})
    sim.run(1.0)
    assert upload(sim, box_items(sim, 3.5)) == ACCEPTED  # the north face at x = 3.5 m
    ap_guided_hover(sim)
    v, t0 = 0.9, sim.t
    pos_vel = 64 | 128 | 256 | 1024 | 2048  # position and velocity

    def target():
        return sim.setpoint(x=v * (sim.t - t0), y=0.0, z=-5.0, vx=v, mask=pos_vel)

    sim.stream = target
    inside = []  # (target x, vehicle x, refused so far) while no breach
    assert sim.run(20.0, lambda: sim.mode() != "GUIDED" or inside.append(
        (v * (sim.t - t0), sim.ap.est.x, sim.ap.setpoints_refused)) and False)
    assert sim.mode() == "BRAKE" and "Polygon fence breached" in sim.statustexts
    x_breach = sim.ap.est.x
    # no breach inside the polygon, also within FENCE_MARGIN (2 m) of it: it flew in GUIDED
    # up to the face and breached at its own crossing (the fence is checked at 10 Hz)
    assert max(x for _, x, _ in inside) > 3.4
    assert 3.5 <= x_breach < 3.5 + v / 10.0 + 0.05
    # targets beyond the face were refused before the vehicle got there
    refused_at = [x for tx, x, n in inside if n > 0]
    assert refused_at and min(refused_at) < 3.5
    sim.stream = None
    sim.run(8.0)
    x_stop = sim.ap.est.x
    assert 0.8 < x_stop - x_breach < 2.0 and abs(sim.ap.quad.state.vx) < 0.05
    sim.run(5.0)
    assert sim.mode() == "BRAKE" and abs(sim.ap.est.x - x_stop) < 0.05  # and holds
