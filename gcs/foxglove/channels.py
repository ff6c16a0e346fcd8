"""A recording's topics as Foxglove channels (docs/foxglove.md, "Channels").

A `ChannelSpec` is what a channel is: topic, message encoding, schema name, schema
encoding and schema bytes. `spec_for_record` / `events_spec` build it exactly as the
recorder registers the channel in the MCAP file (gcs.recorder: the jsonschema serialised
by orjson, named by its "title"), so a Foxglove client is advertised the recording's own
schemas byte for byte; `spec_from_mcap` builds it from a recording's channel and schema
records (replay). `ChannelSet` owns the foxglove channels of one `foxglove.Context`,
created lazily per topic (the first message of a topic advertises it to every client, and a
client connecting later is advertised every channel at once by the SDK).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import foxglove
import orjson

from gcs.events import events_json_schema
from gcs.recorder import DecodedRecord
from protocol.logschema import EVENTS_TOPIC

JSON_ENCODING = "json"  #: message encoding of every decoded channel
SCHEMA_ENCODING = "jsonschema"  #: schema encoding of every decoded channel


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """One channel as advertised: topic, message encoding, schema (name, encoding, bytes).

    schema_data empty with schema_encoding "": a schemaless channel (not used for JSON topics)."""

    topic: str
    schema_name: str
    schema_data: bytes
    message_encoding: str = JSON_ENCODING
    schema_encoding: str = SCHEMA_ENCODING


def schema_spec(topic: str, schema: dict[str, Any]) -> ChannelSpec:
    """The spec of a JSON channel whose jsonschema is `schema`, as logio's McapWriter.json_channel
    registers it: the name is the schema's "title" (else the topic), the bytes orjson's."""
    return ChannelSpec(topic, str(schema.get("title", topic)), orjson.dumps(schema))


def spec_for_record(record: DecodedRecord) -> ChannelSpec:
    """The channel of a decoded MAVLink record (gcs.recorder.decoded_record)."""
    return schema_spec(record.topic, record.schema)


def events_spec() -> ChannelSpec:
    """The /gcs/events channel (gcs.events.events_json_schema)."""
    return schema_spec(EVENTS_TOPIC, events_json_schema())


def spec_from_mcap(topic: str, message_encoding: str, schema_name: str, schema_encoding: str,
                   schema_data: bytes) -> ChannelSpec:
    """The spec of a channel read from a recording (its Channel and Schema records), for replay."""
    return ChannelSpec(topic, schema_name, bytes(schema_data), message_encoding, schema_encoding)


class ChannelSet:
    """The foxglove channels of one context, one per topic, created on first use (thread-safe).

    `channel(spec)` returns the topic's channel (created and so advertised the first time);
    `log(spec, data, log_time_ns)` logs one message's bytes (a C call; the SDK copies the
    bytes to each subscribed client's queue and returns). `subscribed(topic)`: whether any
    client subscribes to the topic, so a caller can skip encoding what nobody reads."""

    def __init__(self, context: foxglove.Context) -> None:
        self._context = context
        self._channels: dict[str, foxglove.Channel] = {}
        self._lock = threading.Lock()

    def channel(self, spec: ChannelSpec) -> foxglove.Channel:
        ch = self._channels.get(spec.topic)
        if ch is not None:
            return ch
        with self._lock:
            ch = self._channels.get(spec.topic)
            if ch is None:
                schema = (foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data)
                          if spec.schema_encoding else None)
                ch = foxglove.Channel(spec.topic, schema=schema, message_encoding=spec.message_encoding,
                                      context=self._context)
                self._channels[spec.topic] = ch
        return ch

    def get(self, topic: str) -> foxglove.Channel | None:
        """The topic's channel if it exists."""
        return self._channels.get(topic)

    def log(self, spec: ChannelSpec, data: bytes, log_time_ns: int) -> None:
        self.channel(spec).log(data, log_time=log_time_ns)

    def subscribed(self, topic: str) -> bool:
        ch = self._channels.get(topic)
        return ch is not None and ch.has_sinks()

    def topics(self) -> list[str]:
        """The topics with a channel, in creation order."""
        return list(self._channels)

    def close(self) -> None:
        """Close every channel (unadvertised to the clients)."""
        with self._lock:
            channels, self._channels = list(self._channels.values()), {}
        for ch in channels:
            ch.close()
