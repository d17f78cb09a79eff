"""The link-loss failsafe model of each flavour (parameters -> meaning, action -> parameters),
without a vehicle; tests/integration/test_failsafe_interop.py runs it against the mocks."""

from __future__ import annotations

import pytest

from vehicles.autopilots import autopilot_for
from vehicles.failsafe import LINK_LOSS_ACTIONS

PX4_STOCK = {"NAV_DLL_ACT": 0, "COM_DL_LOSS_T": 10, "COM_FAIL_ACT_T": 5, "COM_OBL_RC_ACT": 0,
             "COM_OF_LOSS_T": 1}
AP_STOCK = {"FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5, "FS_OPTIONS": 16, "GUID_TIMEOUT": 3}


def test_px4_stock_failsafe_and_settings() -> None:
    px4 = autopilot_for("px4")
    fs = px4.failsafe_from_parameters(PX4_STOCK)
    assert (fs.gcs_loss_action, fs.gcs_loss_timeout) == ("none", 10)
    assert (fs.offboard_loss_action, fs.offboard_loss_timeout) == ("position", 1)
    assert fs.ignored_in == ("AUTO.LAND", "AUTO.PRECLAND") and not fs.gcs_loss_enabled
    assert "NAV_DLL_ACT 0" in fs.describe() and "nothing" in fs.describe()
    assert fs.explain()[0].startswith("NAV_DLL_ACT = 0: disabled")
    want = {"hold": (1, 5), "rtl": (2, 3), "land": (3, 4)}
    for action in LINK_LOSS_ACTIONS:
        s = px4.failsafe_settings(action, None, PX4_STOCK)
        assert (s["NAV_DLL_ACT"], s["COM_OBL_RC_ACT"]) == want[action]
        assert px4.failsafe_from_parameters({**PX4_STOCK, **s}).gcs_loss_action == action
    assert px4.failsafe_settings("land", 7.4, PX4_STOCK)["COM_DL_LOSS_T"] == 7
    for bad in (4.0, 301.0, float("nan")):
        with pytest.raises(ValueError, match="COM_DL_LOSS_T"):
            px4.failsafe_settings("land", bad, PX4_STOCK)
    assert px4.failsafe_from_parameters({**PX4_STOCK, "NAV_DLL_ACT": 4}).gcs_loss_action == \
        "unknown"


def test_ardupilot_stock_failsafe_and_settings() -> None:
    ap = autopilot_for("ardupilot")
    fs = ap.failsafe_from_parameters(AP_STOCK)
    assert (fs.gcs_loss_action, fs.gcs_loss_timeout) == ("none", 5)
    assert (fs.offboard_loss_action, fs.offboard_loss_timeout) == ("hold", 3)
    assert "BRAKE" in fs.ignored_in and "LAND" not in fs.ignored_in
    s = ap.failsafe_settings("hold", 4.0, AP_STOCK)
    assert list(s) == ["FS_OPTIONS", "FS_GCS_TIMEOUT", "FS_GCS_ENABLE"]  # enable last
    assert s == {"FS_OPTIONS": 8, "FS_GCS_TIMEOUT": 4.0, "FS_GCS_ENABLE": 7}
    assert ap.failsafe_settings("land", None, {**AP_STOCK, "FS_OPTIONS": 35})["FS_OPTIONS"] == 43
    now = ap.failsafe_from_parameters({**AP_STOCK, **s})
    assert now.gcs_loss_action == "hold" and now.ignored_in == ("LAND",)
    assert "Brake" in now.meanings["FS_GCS_ENABLE"]
    with pytest.raises(ValueError, match="FS_GCS_TIMEOUT"):
        ap.failsafe_settings("rtl", 1.0, AP_STOCK)
    with pytest.raises(ValueError, match="use one of hold, rtl, land"):
        ap.failsafe_settings("terminate", None, AP_STOCK)
