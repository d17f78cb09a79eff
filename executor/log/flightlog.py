"""The flight log: ``flight-<time>.mcap``, written while flying, readable even if cut short.

Format version 1
================
An MCAP file (profile ``stlfleet-flight``), chunked (64 KiB chunks, zstd), the chunk in progress
finished and the file flushed and fsync'ed at least every ``flush_period`` (0.5 s), so a log cut
by SIGKILL or power loss is readable up to its last flushed chunk with a non-seeking reader.
``log_time`` of every message is the wall clock (ns since the epoch) — the embedded plan too, at
the flight's start (so the log's timeline is the flight's) — and the payloads carry ``t``,
the executor clock in seconds (since the executor started; at a speedup K it runs K times faster
than the wall clock, like the mocks' simulated time). The ``mission_start`` event carries
``clock_offset``, the executor clock at mission time 0: mission time = t − clock_offset.
:func:`read_flight_log` returns mission times (``t`` as recorded when the mission never began).

==================================  ==========  ================================================
topic                               encoding    content
==================================  ==========  ================================================
``/flight/meta``                    json        once: version, mission, vehicle ids, Ts, speedup,
                                                autopilots, URLs, start time (ns)
``/stlfleet/...`` (plan_io)         json        the plan flown: plan_io's mission, plan and
                                                trajectory channels and its scene (protobuf),
                                                at the flight's start time (``/plan`` JSON
                                                without plan_io); the reader returns a ``Plan``
``/vehicles/<id>/mavlink/<MSG>``    json        every MAVLink message received from the vehicle,
                                                decoded (``to_dict()``) plus ``t``
``/vehicles/<id>/state``            json        the vehicle state in mission ENU (each
                                                LOCAL_POSITION_NED): t, position, velocity,
                                                position_ned, velocity_ned, roll, pitch, yaw,
                                                mode, armed, offboard, landed, battery_voltage,
                                                battery_remaining_pct (0-100), estimator_ok
``/vehicles/<id>/pose``             protobuf    ``foxglove.PoseInFrame`` (frame ``world``: mission
                                                ENU, the frame of the plan's scene)
``/vehicles/<id>/fix``              protobuf    ``foxglove.LocationFix`` (GLOBAL_POSITION_INT)
``/vehicles/<id>/setpoint``         json        every setpoint sent: tick, t, phase, p, v, a, yaw,
                                                yaw_rate (mission ENU: the reference, without
                                                the drag term) and ``ned`` [x y z vx vy vz ax
                                                ay az yaw yaw_rate] as sent in
                                                SET_POSITION_TARGET_LOCAL_NED (acceleration
                                                with the drag feed-forward a + k·v, velocity
                                                with the velocity-bias term v + b̂); logs
                                                written before the yaw rate was sent have ten
                                                NED values and no yaw_rate
``/vehicles/<id>/drag``             json        1 Hz: the online drag feed-forward estimate
                                                (:mod:`vehicles.drag`): t, k (1/s), lag (s,
                                                the residual lag of the recent motion, null
                                                without), samples (updates of k so far)
``/vehicles/<id>/velocity_bias``    json        1 Hz: the velocity-estimate feed-forward
                                                (:mod:`vehicles.velocity_bias`): t, north,
                                                east (m/s, added to the velocity sent), span
                                                (s of samples), resets (estimator resets)
``/vehicles/<id>/command``          json        every command: name, params, result, attempts,
                                                statustext
``/vehicles/<id>/link``             json        link statistics at 1 Hz (heartbeat age, loss,
                                                round-trip latency)
``/flight/events``                  json        events: t, kind, level, vehicle, text (mode and
                                                arming changes, failsafes, phases, refusals)
``/events``                         protobuf    the same events as ``foxglove.Log``
``/operator``                       json        operator actions (interrupts)
``/flight/stats``                   json        at the end: streamer ticks, late, skipped
``/vehicles/<id>/tracking``,        json /      the live view's derived topics
``/flight/robustness``,             protobuf    (:mod:`executor.live.view`), written by it into
``/flight/tasks``, ``/flight/scene``            the log: tracking error, robustness so far,
                                                tasks served, trails and replanned segments
==================================  ==========  ================================================

Disk: :meth:`FlightLogWriter.preflight_problems` (called by the preflight) writes and fsyncs what
is queued (a log that cannot be written is refused there) and refuses a file system with less
than twice :func:`estimate_log_bytes` free. A write error during the flight stops the log, not the
flight: one error (``on_error``, an event), the rest dropped, :meth:`FlightLogWriter.close` never
raises; the file is readable up to its last complete chunk.

Event kinds: connect, preflight, dry_run, arm_refused, armed, disarmed, takeoff, transit,
mission_start (clock_offset, ts, start_tick), mission_end, splice, mode, landed_state,
statustext, offboard_lost, vehicle_lost, link_lost, link_ok, interrupt, hold, land, landed,
abort and the *_failed / land_timeout errors.

:func:`read_flight_log` returns a :class:`FlightLog` with typed per-vehicle arrays.
"""

from executor.log.reader import (  # noqa: F401 - the names other rooms import from here
    NED_WIDTH,
    NED_WIDTH_V1,
    FlightEvent,
    FlightLog,
    TruncatedLog,
    VehicleLog,
    _messages_in_file_order,
    _rows,
    read_flight_log,
)
from executor.log.records import (  # noqa: F401
    _LOG_LEVELS,
    _STOP,
    BATCH,
    FORMAT_VERSION,
    JSON_SCHEMAS,
    MCAP_MAGIC,
    MISSION_FRAME,
    PROFILE,
    _json_default,
    _jsonable,
    default_log_path,
    drag_payload,
    event_log_message,
    event_payload,
    fix_message,
    json_bytes,
    json_schema,
    pose_message,
    setpoint_payload,
    state_payload,
)
from executor.log.size import (  # noqa: F401
    COMPRESSION,
    LOG_OVERHEAD_S,
    OTHER_BYTES_PER_S,
    RECORD_BYTES,
    VIEW_BYTES_PER_S,
    LogSizeEstimate,
    _mb,
    estimate_log_bytes,
    free_bytes,
    log_space_problem,
)
from executor.log.writer import FlightLogWriter, plan_to_dict  # noqa: F401
