"""A link's report names its vehicle once on the console ("uav1: vehicle system id 1 at …",
not "uav1: uav1: …")."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from executor.flight.watch import VehicleWatch
from vehicles.link import LinkEvent


def _watch() -> tuple[Any, list[str]]:
    texts: list[str] = []
    w = VehicleWatch.__new__(VehicleWatch)
    w.f = SimpleNamespace(_event=lambda kind, text, **kw: texts.append(text))
    return w, texts


def test_a_link_report_names_its_vehicle_once() -> None:
    w, texts = _watch()
    w.on_link_event("uav1", LinkEvent("pinned", "uav1", "127.0.0.1:14580",
                                      "uav1: vehicle system id 1 at 127.0.0.1:14580", 0.0, 1))
    w.on_link_event("uav2", LinkEvent("pinned", "uav2", "127.0.0.1:14581",
                                      "vehicle system id 2 at 127.0.0.1:14581", 0.0, 2))
    assert texts == ["uav1: vehicle system id 1 at 127.0.0.1:14580",
                     "uav2: vehicle system id 2 at 127.0.0.1:14581"]
