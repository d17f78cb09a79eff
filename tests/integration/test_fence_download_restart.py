"""Regression: a PX4 that ended its SENDLIST stalls a fence read-back for good.

On a slow, lossy link a repeated MISSION_REQUEST_INT for an earlier item can reach PX4 after a
later one: PX4 answers MAV_MISSION_ERROR ("Req. WP was unexpected"), ends the download and then
ignores every further request silently. The read-back (once: "no item 2 of 4 after 10
requests" at 400 ms latency and 20 % loss) starts the download again with a new
MISSION_REQUEST_LIST, which PX4 accepts in IDLE or SENDLIST."""

from __future__ import annotations

from interop import connect, fleet, mission_origin, specs

from vehicles.fence import MissionClient, compare

WS_MIN, WS_MAX = (-10.0, -10.0, 0.0), (10.0, 10.0, 8.0)


def test_a_download_that_px4_ended_is_started_again():
    with fleet(specs(1, "px4")) as f:
        drv = connect(f.urls[0], "px4")
        try:
            fence = drv.workspace_fence(mission_origin(), WS_MIN, WS_MAX)
            drv.upload_fence(fence, action="hold")
            link = drv.link
            real_send = link.send
            sent: list[tuple[str, int]] = []

            def send(msg, *a, **kw):
                kind = msg.get_type()
                if kind in ("MISSION_REQUEST_LIST", "MISSION_REQUEST_INT"):
                    sent.append((kind, int(getattr(msg, "seq", -1))))
                if kind == "MISSION_REQUEST_INT" and int(msg.seq) == 2 and \
                        sent.count(("MISSION_REQUEST_INT", 2)) == 1:
                    # the late repeat of the request for item 0 arrives first: PX4 ends the
                    # download (MISSION_ACK ERROR) and ignores the request for item 2
                    real_send(link.mav.mission_request_int_encode(
                        msg.target_system, msg.target_component, 0, msg.mission_type))
                return real_send(msg, *a, **kw)

            link.send = send
            try:
                items = MissionClient(link, "uav1", timeout=0.5, retries=2).download()
            finally:
                link.send = real_send
            compare(fence.items(), items, "uav1")
            lists = [i for i, (k, _s) in enumerate(sent) if k == "MISSION_REQUEST_LIST"]
            assert len(lists) == 2, sent  # the stalled download, then the one that completed
            stalled = sent[lists[0]:lists[1]]
            assert stalled.count(("MISSION_REQUEST_INT", 2)) == 2, sent  # asked, then again
        finally:
            drv.close()
