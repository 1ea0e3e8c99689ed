"""Shared helpers for the synthetic-data tests: an independent MCAP read-back and TF chaining.

Reads with ``mcap.reader.make_reader`` + ``mcap_ros2.decoder.DecoderFactory``
only, so the checks do not depend on scan2cage's own readers.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from scan2cage.synthetic import objects3d

TEST_EDGE_M = 0.002  # mesh edge for the 3D objects in tests (default is 1.5 mm)


@cache
def object3d(name: str) -> objects3d.Object3D:
    return objects3d.make_object3d(name, edge_length=TEST_EDGE_M)


@dataclass
class DecodedLog:
    profile: str
    channels: dict[str, tuple[str, str]]  # topic → (schema name, message encoding)
    channel_metadata: dict[str, dict[str, str]]
    messages: list[tuple[str, int, Any]]  # (topic, log_time, decoded message)
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, tuple[str, bytes]]  # name → (media type, data)

    def of(self, topic: str) -> list[tuple[int, Any]]:
        return [(t, m) for top, t, m in self.messages if top == topic]

    def generation(self) -> dict:
        return json.loads(self.attachments["generation.json"][1])


def read_log(path: Path) -> DecodedLog:
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding)
                    for c in summary.channels.values()}
        channel_metadata = {c.topic: dict(c.metadata) for c in summary.channels.values()}
        messages = [(ch.topic, msg.log_time, dec)
                    for _, ch, msg, dec in reader.iter_decoded_messages(log_time_order=True)]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, bytes(a.data)) for a in reader.iter_attachments()}
        profile = reader.get_header().profile
    return DecodedLog(profile, channels, channel_metadata, messages, metadata, attachments)


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def transform_matrix(t: Any) -> np.ndarray:
    m = np.eye(4)
    q = t.transform.rotation
    m[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    v = t.transform.translation
    m[:3, 3] = [v.x, v.y, v.z]
    return m


def world_from(log: DecodedLog, frame: str, stamp: int) -> np.ndarray:
    """Pose of ``frame`` in ``world`` at ``stamp``: /tf at that exact stamp, then /tf_static."""
    edges: dict[str, tuple[str, np.ndarray]] = {}
    for _, msg in log.of("/tf_static"):
        for t in msg.transforms:
            edges[t.child_frame_id] = (t.header.frame_id, transform_matrix(t))
    for _, msg in log.of("/tf"):
        for t in msg.transforms:
            if stamp_ns(t.header) == stamp:
                edges[t.child_frame_id] = (t.header.frame_id, transform_matrix(t))
    pose = np.eye(4)
    while frame != "world":
        parent, m = edges[frame]  # KeyError = missing transform: a test failure
        pose = m @ pose
        frame = parent
    return pose
