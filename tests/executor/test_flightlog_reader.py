"""The flight log's fast MCAP record walker yields exactly what mcap's own reader does."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from executor.log.flightlog import TruncatedLog, _messages_in_file_order
from planning.plan_io import write_plan


def _reference(data: bytes) -> list[tuple[str, str, bytes]]:
    out = []
    reader = NonSeekingReader(io.BytesIO(data), validate_crcs=True)
    for _schema, channel, message in reader.iter_messages(log_time_order=False):
        out.append((channel.topic, channel.message_encoding, bytes(message.data)))
    return out


@pytest.fixture(scope="module")
def plan_bytes(tmp_path_factory, turbine_plan) -> bytes:
    """A plan file (JSON and protobuf channels) followed by many small chunks of JSON."""
    path = write_plan(turbine_plan, tmp_path_factory.mktemp("walker") / "plan.mcap")
    return Path(path).read_bytes()


@pytest.fixture(scope="module")
def chunked_bytes() -> bytes:
    out = io.BytesIO()
    writer = Writer(out, chunk_size=2048, compression=CompressionType.ZSTD)
    writer.start(profile="test", library="test")
    schema = writer.register_schema(name="s", encoding="jsonschema", data=b"{}")
    channels = [writer.register_channel(topic=f"/vehicles/uav{i}/state",
                                        message_encoding="json", schema_id=schema)
                for i in range(3)]
    for k in range(2000):
        writer.add_message(channel_id=channels[k % 3], log_time=k, publish_time=k,
                           data=json.dumps({"k": k, "p": [k * 0.1, 1.0, 2.0]}).encode())
    writer.finish()
    return out.getvalue()


def test_walker_matches_mcap_reader(plan_bytes: bytes) -> None:
    ours = [(t, e, bytes(d)) for t, e, d in _messages_in_file_order(io.BytesIO(plan_bytes))]
    reference = _reference(plan_bytes)
    assert len(ours) > 100
    assert ours == reference


def test_walker_matches_mcap_reader_on_many_chunks(chunked_bytes: bytes) -> None:
    ours = [(t, e, bytes(d)) for t, e, d in _messages_in_file_order(io.BytesIO(chunked_bytes))]
    assert len(ours) == 2000 and ours == _reference(chunked_bytes)


def test_walker_on_a_cut_file_yields_a_prefix_then_raises(chunked_bytes: bytes) -> None:
    reference = _reference(chunked_bytes)
    cut = chunked_bytes[: len(chunked_bytes) // 2]
    got = []
    with pytest.raises(TruncatedLog):
        for item in _messages_in_file_order(io.BytesIO(cut)):
            got.append((item[0], item[1], bytes(item[2])))
    assert 0 < len(got) < len(reference)
    assert got == reference[: len(got)]


def test_walker_rejects_a_file_that_is_not_mcap() -> None:
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(_messages_in_file_order(io.BytesIO(b"PK\x03\x04 not mcap at all")))
