"""RFP/1, the raw-frame protocol of the payload's network cameras (one TCP or Unix-socket stream each).

A camera (or the small bridge process beside a camera that only speaks USB/V4L2) serves one
stream; the payload is its only client. Every message is a 16-byte header and a payload, all
little-endian::

    offset size  field
    0      4     magic   b"RFP1"
    4      1     type    (below)
    5      1     flags   0
    6      2     header_version 1
    8      4     payload_len  bytes after the header
    12     4     reserved 0

Types and payloads:

``HELLO`` (camera -> payload, first message): ``u16 width_px, u16 height_px, u8 pixfmt,
u8 modality (1 RGB, 2 thermal, 4 event), u16 name_len, name (UTF-8)``.

``TRIGGER`` (payload -> camera): ``u64 host_tag``. The trigger line: the camera starts an
exposure when it receives it (its own clock stamps that instant). ``host_tag`` is opaque to the
camera and echoed in the frame (a hardware line carries no data; there the camera counts edges).

``CLOCK_REQ`` (payload -> camera): ``u64 t1_host_ns``. ``CLOCK_RESP`` (camera -> payload):
``u64 t1_host_ns, u64 t2_cam_ns (request received), u64 t3_cam_ns (response sent)``: a PTP-like
two-way exchange from which the payload estimates the camera clock's offset and skew.

``FRAME`` (camera -> payload): ``u32 seq, u64 host_tag, u64 t_trigger_cam_ns, u64
t_exposure_mid_cam_ns, u32 exposure_ns, u16 width_px, u16 height_px, u8 pixfmt, u8 pad,
u16 pad, u32 stride_bytes``, then ``height * stride`` bytes of pixels, rows top first.
Timestamps are the camera's own clock (ns, arbitrary epoch, free-running).

``EVENTS`` (event camera -> payload): raw Prophesee EVT 3.0 bytes. The messages of one stream
concatenate into one EVT 3.0 stream (the Metavision ``%`` header first), as USB transfers of a
Prophesee sensor do; the EVT 3.0 time base is the camera clock in microseconds.

Pixel formats: ``RGB8`` (3 bytes R, G, B), ``GRAY8``, ``Y16`` (little-endian 16-bit thermal counts,
FLIR Boson/Lepton style raw).
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

MAGIC = b"RFP1"
VERSION = 1
HEADER = struct.Struct("<4sBBHII")
HELLO = struct.Struct("<HHBBH")
TRIGGER = struct.Struct("<Q")
CLOCK_REQ = struct.Struct("<Q")
CLOCK_RESP = struct.Struct("<QQQ")
FRAME = struct.Struct("<IQQQIHHBBHI")
MAX_PAYLOAD = 64 * 1024 * 1024


class MsgType(IntEnum):
    HELLO = 1
    TRIGGER = 2
    CLOCK_REQ = 3
    CLOCK_RESP = 4
    FRAME = 5
    EVENTS = 6


class PixFmt(IntEnum):
    RGB8 = 1
    GRAY8 = 2
    Y16 = 3


_CHANNELS = {PixFmt.RGB8: 3, PixFmt.GRAY8: 1, PixFmt.Y16: 1}
_DTYPE: dict[PixFmt, np.dtype] = {PixFmt.RGB8: np.dtype(np.uint8), PixFmt.GRAY8: np.dtype(np.uint8),
                                   PixFmt.Y16: np.dtype("<u2")}


class ProtocolError(ValueError):
    """Bytes on the stream that are not RFP/1 (bad magic, version, length or frame geometry)."""


@dataclass(frozen=True)
class FrameHeader:
    """The fixed part of a FRAME message; times in the camera's own clock (ns)."""

    seq: int
    host_tag: int
    t_trigger_cam_ns: int
    t_exposure_mid_cam_ns: int
    exposure_ns: int
    width_px: int
    height_px: int
    pixfmt: PixFmt
    stride_bytes: int


def pack(kind: MsgType, payload: bytes = b"") -> bytes:
    return HEADER.pack(MAGIC, int(kind), 0, VERSION, len(payload), 0) + payload


def pack_frame(header: FrameHeader, image: np.ndarray) -> bytes:
    """A FRAME message of ``image`` ((H, W, 3) uint8, (H, W) uint8 or (H, W) uint16)."""
    data = np.ascontiguousarray(image.astype(_DTYPE[header.pixfmt], copy=False)).tobytes()
    fixed = FRAME.pack(header.seq, header.host_tag, header.t_trigger_cam_ns, header.t_exposure_mid_cam_ns,
                       header.exposure_ns, header.width_px, header.height_px, int(header.pixfmt), 0, 0,
                       header.stride_bytes)
    return pack(MsgType.FRAME, fixed + data)


def pixfmt_of(image: np.ndarray) -> PixFmt:
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        return PixFmt.RGB8
    if image.ndim == 2 and image.dtype == np.uint16:
        return PixFmt.Y16
    if image.ndim == 2 and image.dtype == np.uint8:
        return PixFmt.GRAY8
    raise ValueError(f"no RFP/1 pixel format for shape {image.shape} dtype {image.dtype}")


def unpack_frame(payload: bytes) -> tuple[FrameHeader, np.ndarray]:
    """Header and (H, W[, 3]) image of a FRAME payload; :class:`ProtocolError` if inconsistent."""
    if len(payload) < FRAME.size:
        raise ProtocolError(f"FRAME payload of {len(payload)} bytes is shorter than its {FRAME.size}-byte header")
    seq, tag, t_trig, t_exp, exp_ns, w, h, fmt, _, _, stride = FRAME.unpack_from(payload)
    try:
        pixfmt = PixFmt(fmt)
    except ValueError as exc:
        raise ProtocolError(f"FRAME pixel format {fmt} unknown; allowed: {[f.name for f in PixFmt]}") from exc
    bpp = _CHANNELS[pixfmt] * _DTYPE[pixfmt].itemsize
    if w == 0 or h == 0 or stride < w * bpp or len(payload) - FRAME.size != h * stride:
        raise ProtocolError(f"FRAME {w}x{h} {pixfmt.name} stride {stride}: {len(payload) - FRAME.size} pixel bytes")
    rows = np.frombuffer(payload, np.uint8, offset=FRAME.size).reshape(h, stride)[:, : w * bpp]
    image = np.ascontiguousarray(rows).view(_DTYPE[pixfmt]).reshape((h, w, 3) if pixfmt == PixFmt.RGB8 else (h, w))
    return FrameHeader(seq, tag, t_trig, t_exp, exp_ns, w, h, pixfmt, stride), image


def recv_exact(sock: socket.socket, n: int) -> bytes:
    """Exactly ``n`` bytes; ``ConnectionError`` when the peer closes first."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        k = sock.recv_into(view[got:], n - got)
        if k == 0:
            raise ConnectionError("RFP/1 peer closed the stream")
        got += k
    return bytes(buf)


def recv_message(sock: socket.socket) -> tuple[MsgType, bytes]:
    """The next (type, payload); :class:`ProtocolError` on bad bytes, ``ConnectionError`` on close."""
    magic, kind, _, version, length, _ = HEADER.unpack(recv_exact(sock, HEADER.size))
    if magic != MAGIC:
        raise ProtocolError(f"bad RFP/1 magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise ProtocolError(f"RFP/1 header version {version} not supported (expected {VERSION})")
    if length > MAX_PAYLOAD:
        raise ProtocolError(f"RFP/1 payload of {length} bytes exceeds {MAX_PAYLOAD}")
    try:
        msg_type = MsgType(kind)
    except ValueError as exc:
        raise ProtocolError(f"RFP/1 message type {kind} unknown") from exc
    return msg_type, recv_exact(sock, length)


def parse_endpoint(url: str) -> tuple[int, object]:
    """``tcp:HOST:PORT`` or ``unix:/path`` -> (address family, address); ValueError naming the forms."""
    if url.startswith("unix:"):
        return socket.AF_UNIX, url[5:]
    if url.startswith("tcp:"):
        host, _, port = url[4:].rpartition(":")
        if host and port.isdigit() and 0 < int(port) < 65536:
            return socket.AF_INET, (host, int(port))
    raise ValueError(f"bad camera endpoint {url!r}; allowed: tcp:HOST:PORT, unix:/PATH")
