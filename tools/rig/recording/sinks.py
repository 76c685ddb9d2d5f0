"""Where a recorder's messages go: an MCAP file (McapSink) and foxglove-sdk's WebSocket
server (FoxgloveSink, the live view). Each takes write(spec, data, log_time_ns,
publish_time_ns, sequence) and close().
"""

import json
import os

import foxglove
from mcap.writer import CompressionType, Writer

LIBRARY = "stewart-recorder"


class McapSink:
    """An MCAP file (the `mcap` package's writer, zstd chunks), rotated after `max_bytes` or
    `max_seconds` of log time: path, then stem.1.mcap, stem.2.mcap, ..."""

    def __init__(self, path, max_bytes=None, max_seconds=None, chunk_size=1 << 20):
        self.path = path
        self.max_bytes = max_bytes
        self.max_ns = None if max_seconds is None else int(max_seconds * 1e9)
        self.chunk_size = chunk_size
        self.paths = []
        self.metadata = {}  # name -> dict, written into every file
        self._writer = None
        self.messages = 0

    def _open(self, t_ns):
        stem, ext = os.path.splitext(self.path)
        path = self.path if not self.paths else "%s.%d%s" % (stem, len(self.paths), ext or ".mcap")
        d = os.path.dirname(os.path.abspath(path))
        os.makedirs(d, exist_ok=True)
        self._file = open(path, "wb")
        w = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library=LIBRARY)
        self._writer = w
        self._schemas = {}  # (name, encoding, data) -> id
        self._channels = {}  # topic -> id
        self._opened_ns = t_ns
        self.paths.append(path)

    def _rotate_due(self, t_ns):
        if self.max_bytes is not None and self._file.tell() >= self.max_bytes:
            return True
        return self.max_ns is not None and t_ns - self._opened_ns >= self.max_ns

    def write(self, spec, data, log_time_ns, publish_time_ns, sequence):
        if self._writer is None:
            self._open(log_time_ns)
        elif self._rotate_due(log_time_ns):
            self._finish()
            self._open(log_time_ns)
        w = self._writer
        cid = self._channels.get(spec.topic)
        if cid is None:
            key = (spec.schema_name, spec.schema_encoding, spec.schema_data)
            sid = self._schemas.get(key)
            if sid is None:
                sid = self._schemas[key] = w.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema_data
                )
            cid = self._channels[spec.topic] = w.register_channel(
                spec.topic, spec.message_encoding, sid
            )
        w.add_message(cid, log_time_ns, data, publish_time_ns, sequence=sequence & 0xFFFFFFFF)
        self.messages += 1

    def set_metadata(self, name, fields):
        self.metadata[name] = fields

    def _finish(self):
        for name, fields in self.metadata.items():
            self._writer.add_metadata(
                name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in fields.items()}
            )
        self._writer.finish()
        self._file.close()
        self._writer = None

    def close(self):
        if self._writer is None and not self.paths:
            self._open(0)  # a run with no message still leaves its file (and metadata)
        if self._writer is not None:
            self._finish()


class FoxgloveSink:
    """A foxglove-sdk WebSocket server (its own Context) with one channel per Spec, created on
    the first message. Messages are logged with their log time."""

    def __init__(self, host="127.0.0.1", port=8765, name="stewart"):
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.host = host
        self.port = self.server.port
        self._channels = {}

    def write(self, spec, data, log_time_ns, publish_time_ns, sequence):
        ch = self._channels.get(spec.topic)
        if ch is None:
            schema = foxglove.Schema(
                name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
            )
            ch = self._channels[spec.topic] = foxglove.Channel(
                spec.topic,
                schema=schema,
                message_encoding=spec.message_encoding,
                context=self.context,
            )
        ch.log(data, log_time=log_time_ns)

    def close(self):
        for ch in self._channels.values():
            ch.close()
        self.server.stop()
