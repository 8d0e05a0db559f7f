"""Protobuf bytes of Foxglove's pose messages for a whole fleet at once (numpy, no per-pose objects).

``foxglove.PoseInFrame``, ``foxglove.PosesInFrame`` and ``foxglove.FrameTransforms``
for V vehicles (and N + 1 poses of a horizon each) are thousands of small objects
when built one by one; here they are one structured array, written in the protobuf
wire format (every field present, fixed 64-bit doubles) and cut into messages. Any
protobuf reader decodes them with Foxglove's schemas (the tests do, with
``foxglove-schemas-protobuf``).

Examples
--------
>>> import numpy as np
>>> msg = pose_in_frame(1_000_000_005, np.array([[1.0, 0.0, 0.0]]), np.array([[0, 0, 0, 1.0]]))[0]
>>> len(msg), msg[:2].hex()
(82, '0a04')
"""

from __future__ import annotations

import numpy as np

from flotilla.models.base import Array

#: ``foxglove.Pose`` with every field present: 67 bytes
POSE = np.dtype(
    [
        ("tag_position", "u1"), ("len_position", "u1"),
        ("tag_x", "u1"), ("x", "<f8"), ("tag_y", "u1"), ("y", "<f8"), ("tag_z", "u1"), ("z", "<f8"),
        ("tag_orientation", "u1"), ("len_orientation", "u1"),
        ("tag_qx", "u1"), ("qx", "<f8"), ("tag_qy", "u1"), ("qy", "<f8"),
        ("tag_qz", "u1"), ("qz", "<f8"), ("tag_qw", "u1"), ("qw", "<f8"),
    ]
)  # fmt: skip


def varint(n: int) -> bytes:
    """The protobuf varint of a non-negative integer.

    Examples
    --------
    >>> varint(300).hex()
    'ac02'
    """
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (wire type 2)."""
    return varint(number << 3 | 2) + varint(len(payload)) + payload


def timestamp(t_ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` (seconds, nanos)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return b"\x08" + varint(sec) + b"\x10" + varint(nsec)


def _records(P: Array, Q: Array, tags: tuple[int, int]) -> np.ndarray:
    """A Vector3 (27 bytes) and a Quaternion (36 bytes) as fields with these two tags."""
    a = np.empty(P.shape[:-1], POSE)
    a["tag_position"], a["len_position"] = tags[0], 27
    a["tag_orientation"], a["len_orientation"] = tags[1], 36
    a["tag_x"], a["tag_y"], a["tag_z"] = 0x09, 0x11, 0x19
    a["tag_qx"], a["tag_qy"], a["tag_qz"], a["tag_qw"] = 0x09, 0x11, 0x19, 0x21
    a["x"], a["y"], a["z"] = P[..., 0], P[..., 1], P[..., 2]
    a["qx"], a["qy"], a["qz"], a["qw"] = Q[..., 0], Q[..., 1], Q[..., 2], Q[..., 3]
    return a


def poses(P: Array, Q: Array) -> np.ndarray:
    """``Pose`` records for positions ``P`` (..., 3) and orientations ``Q`` (..., 4) ``(x, y, z, w)``."""
    return _records(P, Q, (0x0A, 0x12))


def _split(buf: bytes, n: int) -> list[bytes]:
    size = len(buf) // n if n else 0
    return [buf[i * size : (i + 1) * size] for i in range(n)]


def pose_in_frame(t_ns: int, P: Array, Q: Array, frame: str = "world") -> list[bytes]:
    """One ``foxglove.PoseInFrame`` per row of ``P`` (V, 3) and ``Q`` (V, 4)."""
    head = field(1, timestamp(t_ns)) + field(2, frame.encode())
    V = P.shape[0]
    dt = np.dtype([("head", "u1", (len(head),)), ("tag", "u1"), ("len", "u1"), ("pose", POSE)])
    a = np.empty(V, dt)
    a["head"] = np.frombuffer(head, np.uint8)
    a["tag"], a["len"] = 0x1A, POSE.itemsize
    a["pose"] = poses(P, Q)
    return _split(a.tobytes(), V)


def poses_in_frame(t_ns: int, P: Array, Q: Array, frame: str = "world") -> list[bytes]:
    """One ``foxglove.PosesInFrame`` per vehicle: ``P`` (V, M, 3), ``Q`` (V, M, 4)."""
    head = field(1, timestamp(t_ns)) + field(2, frame.encode())
    V, M = P.shape[:2]
    item = np.dtype([("tag", "u1"), ("len", "u1"), ("pose", POSE)])
    dt = np.dtype([("head", "u1", (len(head),)), ("poses", item, (M,))])
    a = np.empty(V, dt)
    a["head"] = np.frombuffer(head, np.uint8)
    a["poses"]["tag"], a["poses"]["len"] = 0x1A, POSE.itemsize
    a["poses"]["pose"] = poses(P, Q)
    return _split(a.tobytes(), V)


def frame_transforms(
    t_ns: int, children: list[bytes], P: Array, Q: Array, parent: str = "world"
) -> bytes:
    """One ``foxglove.FrameTransforms``: ``parent`` → each child at ``P`` (V, 3), ``Q`` (V, 4).

    ``children`` are the child frames' ``child_frame_id`` fields, as :func:`child_fields` gives them.
    """
    head = field(1, timestamp(t_ns)) + field(2, parent.encode())
    # fields 4 (translation) and 5 (rotation) of a FrameTransform: the layout of a Pose
    tail = _split(_records(P, Q, (0x22, 0x2A)).tobytes(), P.shape[0])
    sizes: dict[int, bytes] = {}
    out: list[bytes] = []
    for c, x in zip(children, tail):
        n = len(head) + len(c) + len(x)
        if n not in sizes:
            sizes[n] = b"\x0a" + varint(n)
        out += (sizes[n], head, c, x)
    return b"".join(out)


def child_fields(names: list[str]) -> list[bytes]:
    """The ``child_frame_id`` fields (3) of these frame names, for :func:`frame_transforms`."""
    return [field(3, n.encode()) for n in names]


__all__ = [
    "POSE",
    "child_fields",
    "field",
    "frame_transforms",
    "pose_in_frame",
    "poses",
    "poses_in_frame",
    "timestamp",
    "varint",
]
