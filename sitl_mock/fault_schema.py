"""The faults file's schema: one pydantic model per event kind (:mod:`sitl_mock.faults` lists
the kinds and what they do), turned into :class:`~sitl_mock.faults.FaultEvent` values.

A file is a list of events or ``{clock: arming|boot, events: [...]}``; an event's own
``clock`` overrides the file's. Numbers are finite JSON/YAML numbers (not strings, not
booleans); ``duration`` of wind, packet_loss, latency, link_cut and estimator_fail may be
``forever`` (or ``inf``, or null). A key that no kind has is refused; a key of another kind is
ignored (``percent`` on a gust), as the mock always did. Vectors ``enu: [e, n, u]`` become
``ned = (n, e, -u)``; a wind given as ``speed`` s and ``bearing_deg`` β (towards, clockwise
from north) is ``ned = (s cos β, s sin β, 0)``.

A bad file is one line naming the first bad field, ``gust.yaml: events[2].magnitude: must be
>= 0, not -3`` (:func:`parse_document` raises :class:`~sitl_mock.faults.FaultError`); this
module is imported only when a file is read (a mock without faults does not load pydantic).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from sitl_mock.faults import FOREVER, KINDS, FaultError, FaultEvent

_FINITE: dict[str, Any] = {"strict": True, "allow_inf_nan": False}
Number = Annotated[float, Field(**_FINITE)]
NonNegative = Annotated[float, Field(ge=0.0, **_FINITE)]
Percent = Annotated[float, Field(ge=0.0, le=100.0, **_FINITE)]
Vector = tuple[Number, Number, Number]
Clock = Literal["arming", "boot"]
Vec = tuple[float, float, float]


def _forever(v: Any) -> Any:
    return None if isinstance(v, str) and v in ("forever", "inf") else v


#: seconds >= 0, or ``forever`` / ``inf`` / null (None here, :data:`FOREVER` in the event)
Duration = Annotated[NonNegative | None, BeforeValidator(_forever)]


def _missing(field: str, hint: str = "") -> PydanticCustomError:
    return PydanticCustomError("fault_missing", "required" + (f" ({hint})" if hint else ""),
                               {"field": field})


class _Event(BaseModel):
    """Fields every kind has; ``clock`` defaults to the file's (set by :class:`FaultFile`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    KEYS: ClassVar[frozenset[str]] = frozenset()  # every kind's keys (set below)

    at: NonNegative = Field(description="s since arming or boot")
    clock: Clock = "arming"

    @model_validator(mode="before")
    @classmethod
    def _drop_other_kinds_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            return {k: v for k, v in data.items()
                    if k in cls.model_fields or k == "kind" or k not in _Event.KEYS}
        return data

    def _base(self) -> dict[str, Any]:
        return {"at": self.at, "kind": self.kind, "clock": self.clock}  # type: ignore[attr-defined]

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base())


class _Vectored(_Event):
    """``ned: [n, e, d]`` or ``enu: [e, n, u]``."""

    ned: Vector | None = None
    enu: Vector | None = None
    VECTOR_HINT: ClassVar[str] = "or enu"

    @field_validator("ned", "enu", mode="before")
    @classmethod
    def _given_means_a_vector(cls, v: Any) -> Any:
        if v is None:  # absent is None; an explicit null is no vector
            raise ValueError("null")
        return v

    def vector(self) -> Vec | None:
        if self.ned is not None:
            return self.ned
        if self.enu is not None:
            e, n, u = self.enu
            return (n, e, -u)
        return None

    @model_validator(mode="after")
    def _one_vector(self) -> _Vectored:
        if self.ned is not None and self.enu is not None:
            raise PydanticCustomError("fault", "give either ned or enu, not both")
        if self.vector() is None and self.VECTOR_HINT:
            raise _missing("ned", self.VECTOR_HINT)
        return self


class Wind(_Vectored):
    kind: Literal["wind"]
    speed: NonNegative | None = Field(None, description="m/s")
    bearing_deg: Number | None = Field(None, description="towards, clockwise from north")
    turbulence: NonNegative = 0.0
    duration: Duration = None
    VECTOR_HINT: ClassVar[str] = ""  # or speed and bearing_deg

    @model_validator(mode="before")
    @classmethod
    def _vector_wins(cls, data: Any) -> Any:
        """With ``ned``/``enu`` the wind is that vector: ``speed``/``bearing_deg`` ignored."""
        if isinstance(data, dict) and ("ned" in data or "enu" in data):
            return {k: v for k, v in data.items() if k not in ("speed", "bearing_deg")}
        return data

    @model_validator(mode="after")
    def _speed_and_bearing(self) -> Wind:
        if self.vector() is None:
            if self.speed is None:
                raise _missing("speed", "or ned / enu")
            if self.bearing_deg is None:
                raise _missing("bearing_deg")
        return self

    def event(self) -> FaultEvent:
        vec = self.vector()
        if vec is None:
            b = math.radians(self.bearing_deg)  # type: ignore[arg-type]
            vec = (self.speed * math.cos(b), self.speed * math.sin(b), 0.0)  # type: ignore[operator]
        return FaultEvent(**self._base(), vector_ned=vec, turbulence=self.turbulence,
                          duration=_or_forever(self.duration))


class Gust(_Event):
    kind: Literal["gust"]
    bearing_deg: Number = Field(description="towards, clockwise from north")
    magnitude: NonNegative = Field(description="peak A, m/s")
    vertical: Number = 0.0
    duration: float = Field(ge=1e-3, description="period T, s", **_FINITE)

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), bearing_deg=self.bearing_deg,
                          magnitude=self.magnitude, vertical=self.vertical,
                          duration=self.duration)


class Push(_Vectored):
    kind: Literal["push"]

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), vector_ned=self.vector())  # type: ignore[arg-type]


class Shove(_Vectored):
    kind: Literal["shove"]
    duration: float = Field(ge=1e-3, le=60.0, description="s", **_FINITE)
    VECTOR_HINT: ClassVar[str] = "or enu, m/s^2"

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), vector_ned=self.vector(),  # type: ignore[arg-type]
                          duration=self.duration)


class PacketLoss(_Event):
    kind: Literal["packet_loss"]
    percent: Percent = Field(description="0..100")
    direction: Literal["up", "down", "both"] = "both"
    duration: Duration = None

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), percent=self.percent, direction=self.direction,
                          duration=_or_forever(self.duration))


class Latency(_Event):
    kind: Literal["latency"]
    ms: float = Field(ge=0.0, le=60_000.0, description="one-way delay, ms", **_FINITE)
    duration: Duration = None

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), latency_ms=self.ms,
                          duration=_or_forever(self.duration))


class LinkCut(_Event):
    kind: Literal["link_cut"]
    duration: Duration = Field(description="seconds or 'forever'")

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), duration=_or_forever(self.duration))


class Crash(_Event):
    kind: Literal["crash"]


class Battery(_Event):
    kind: Literal["battery"]
    percent: Percent = Field(description="0..100")

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), percent=self.percent)


class EstimatorFail(_Event):
    kind: Literal["estimator_fail"]
    duration: Duration = None

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), duration=_or_forever(self.duration))


class HomeShift(_Event):
    kind: Literal["home_shift"]
    up: float = Field(ge=-50.0, le=50.0, description="m, home altitude change", **_FINITE)

    def event(self) -> FaultEvent:
        return FaultEvent(**self._base(), magnitude=self.up)


MODELS: dict[str, type[_Event]] = {
    "wind": Wind, "gust": Gust, "push": Push, "shove": Shove, "packet_loss": PacketLoss,
    "latency": Latency, "link_cut": LinkCut, "crash": Crash, "battery": Battery,
    "estimator_fail": EstimatorFail, "home_shift": HomeShift,
}
assert tuple(MODELS) == KINDS
_Event.KEYS = frozenset(k for m in MODELS.values() for k in m.model_fields)

AnyEvent = Annotated[Wind | Gust | Push | Shove | PacketLoss | Latency | LinkCut | Crash
                     | Battery | EstimatorFail | HomeShift, Field(discriminator="kind")]


def _or_forever(d: float | None) -> float:
    return FOREVER if d is None else d


class FaultFile(BaseModel):
    """The whole file: its clock and its events."""

    model_config = ConfigDict(extra="forbid")

    clock: Clock = "arming"
    events: list[AnyEvent] = []

    @model_validator(mode="before")
    @classmethod
    def _shape(cls, doc: Any) -> Any:
        """A bare list is the events; ``events: null`` (or empty) none; the file's clock is
        every event's default."""
        if doc is None:
            return {}
        if not isinstance(doc, dict):
            return {"events": doc}
        events = doc.get("events") or []
        clock = doc.get("clock", "arming")
        if isinstance(events, list):
            events = [{"clock": clock, **e} if isinstance(e, dict) else e for e in events]
        return {**doc, "events": events}


# ---- one line per bad file ------------------------------------------------------------------
_NUMBER_TYPES = {"float_type", "float_parsing", "finite_number", "int_type"}
_MAPPING_TYPES = {"model_attributes_type", "model_type", "dict_type"}


def _where(loc: tuple[Any, ...]) -> str:
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out.lstrip(".")


def _line(err: Any) -> str:
    """``events[0].percent: must be <= 100, not 300`` from one pydantic error."""
    loc = list(err["loc"])
    model: type[BaseModel] = FaultFile
    if len(loc) >= 3 and loc[0] == "events" and loc[2] in MODELS:
        model = MODELS[loc.pop(2)]  # the discriminator's tag is the kind, not a field
    ctx = err.get("ctx") or {}
    typ, value = err["type"], err.get("input")
    if "field" in ctx:  # a check of the whole event that names its field
        loc.append(ctx["field"])
    elif len(loc) >= 3 and loc[2] in ("ned", "enu") and typ != "extra_forbidden":
        return f"{_where(tuple(loc[:3]))}: must be a list of 3 numbers"
    where = _where(tuple(loc))
    if typ == "union_tag_invalid":
        kind = value.get("kind") if isinstance(value, dict) else ctx.get("tag")
        return f"{where}.kind: must be one of {', '.join(KINDS)}, not {kind!r}"
    if typ == "union_tag_not_found":
        return f"{where}.kind: required, one of {', '.join(KINDS)}"
    if typ in _MAPPING_TYPES:
        return f"{where}: must be a mapping with 'at' and 'kind'"
    if typ == "list_type":
        return f"{where}: must be a list of events"
    if typ in ("extra_forbidden", "invalid_key"):
        return f"{where}: unknown key"
    if typ == "missing":
        info = model.model_fields.get(str(loc[-1]))
        hint = info.description if info is not None else None
        return f"{where}: required" + (f" ({hint})" if hint else "")
    if typ in _NUMBER_TYPES:
        return f"{where}: must be a finite number, not {value!r}"
    if typ in ("greater_than_equal", "less_than_equal"):
        op, bound = (">=", ctx["ge"]) if typ == "greater_than_equal" else ("<=", ctx["le"])
        return f"{where}: must be {op} {bound:g}, not {value!r}"
    if typ == "literal_error":
        return f"{where}: must be {ctx.get('expected')}, not {value!r}"
    return f"{where}: {str(err['msg']).splitlines()[0]}" if where else str(err["msg"])


def _first(errors: list[Any]) -> Any:
    """The first bad part (pydantic lists them in document order); within it an unknown key
    before the rest (a misspelt key usually explains the missing one)."""
    head = tuple(errors[0]["loc"])
    part = head[:2] if head[:1] == ("events",) else head[:1]
    same = [e for e in errors if tuple(e["loc"])[:len(part)] == part]
    return next((e for e in same if e["type"] == "extra_forbidden"), errors[0])


def parse_document(doc: Any, name: str) -> tuple[FaultEvent, ...]:
    """The events of a parsed YAML document; :class:`FaultError` naming ``name`` and the
    first bad field."""
    try:
        parsed = FaultFile.model_validate(doc)
    except ValidationError as exc:
        raise FaultError(f"{name}: {_line(_first(exc.errors()))}") from None
    return tuple(e.event() for e in parsed.events)
