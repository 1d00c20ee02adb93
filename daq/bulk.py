"""Bulk receive from python-can's SocketCAN raw socket: many frames per system call.

python-can's socketcan ``recv`` costs two system calls per frame (``select`` then ``recvmsg``)
and builds a :class:`can.Message` in Python (``capture_message``). On the car's small ARM board
and inside user-mode Linux the system calls dominate the cost of a frame. Linux's
``recvmmsg(2)`` (not in Python's standard library; called through :mod:`ctypes` from libc)
reads up to ``max_frames`` frames with one call, each with its kernel receive timestamp
(``SO_TIMESTAMPNS``, which python-can sets on its socket), into preallocated buffers that numpy
views as records: no Python code per frame at all.

The bus stays python-can's: it opened and bound the socket, set ``CAN_RAW_FD_FRAMES``, the
kernel ID filters and ``CAN_RAW_ERR_FILTER`` (error frames), the receive-own-messages and
loopback options; this module only reads from ``bus.socket``. The columns it produces are what
python-can's ``capture_message`` would give per frame: ``arbitration_id`` is ``can_id`` masked
with ``CAN_EFF_MASK`` when the EFF flag is set, else with ``CAN_SFF_MASK`` (so also for error
frames, as python-can does), ``is_error_frame`` from ``CAN_ERR_FLAG``, the payload length from
the frame's ``len`` field, the timestamp from the ``SCM_TIMESTAMPNS`` control message.

Used by :class:`itire.daq.reader.Reader` when ``daq.bulk_receive`` is true (the default) and the
bus is python-can's ``SocketcanBus`` on Linux with a libc that has ``recvmmsg``; every other
interface keeps python-can's ``bus.recv``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import select
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x7FF
CANFD_MTU = 72  # struct canfd_frame; struct can_frame is 16 bytes
SO_TIMESTAMPNS = 35  # == SCM_TIMESTAMPNS (asm-generic/socket.h; x86 and ARM alike)
CONTROL_BYTES = 64  # control buffer per message (one cmsghdr + struct timespec needs 32 on LP64)


class _IoVec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):  # glibc's struct msghdr
    _fields_ = [
        ("msg_name", ctypes.c_void_p),
        ("msg_namelen", ctypes.c_uint32),
        ("msg_iov", ctypes.c_void_p),
        ("msg_iovlen", ctypes.c_size_t),
        ("msg_control", ctypes.c_void_p),
        ("msg_controllen", ctypes.c_size_t),
        ("msg_flags", ctypes.c_int),
    ]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("msg_hdr", _MsgHdr), ("msg_len", ctypes.c_uint)]


class _CMsgHdr(ctypes.Structure):
    _fields_ = [("cmsg_len", ctypes.c_size_t), ("cmsg_level", ctypes.c_int), ("cmsg_type", ctypes.c_int)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _uint(size: int) -> str:
    return f"=u{size}"


def _int(size: int) -> str:
    return f"=i{size}"


_SIZE_T = ctypes.sizeof(ctypes.c_size_t)
_LONG = ctypes.sizeof(ctypes.c_long)
#: numpy view of the mmsghdr array: the fields the kernel writes back
_HDR_DTYPE = np.dtype(
    {
        "names": ["controllen", "flags", "msg_len"],
        "formats": [_uint(_SIZE_T), _int(4), _uint(4)],
        "offsets": [
            _MMsgHdr.msg_hdr.offset + _MsgHdr.msg_controllen.offset,
            _MMsgHdr.msg_hdr.offset + _MsgHdr.msg_flags.offset,
            _MMsgHdr.msg_len.offset,
        ],
        "itemsize": ctypes.sizeof(_MMsgHdr),
    }
)
_CMSG_DATA = (ctypes.sizeof(_CMsgHdr) + _SIZE_T - 1) // _SIZE_T * _SIZE_T  # CMSG_ALIGN(sizeof(cmsghdr))
#: the first control message of a slot: header and a struct timespec
_CTRL_DTYPE = np.dtype(
    {
        "names": ["len", "level", "type", "sec", "nsec"],
        "formats": [_uint(_SIZE_T), _int(4), _int(4), _int(_LONG), _int(_LONG)],
        "offsets": [0, _CMsgHdr.cmsg_level.offset, _CMsgHdr.cmsg_type.offset, _CMSG_DATA, _CMSG_DATA + _LONG],
        "itemsize": CONTROL_BYTES,
    }
)
_CTRL_NEED = _CMSG_DATA + ctypes.sizeof(_TimeSpec)
#: struct canfd_frame (a struct can_frame is its first 16 bytes)
_FRAME_DTYPE = np.dtype(
    {
        "names": ["can_id", "len", "flags", "data"],
        "formats": ["=u4", "u1", "u1", ("u1", 64)],
        "offsets": [0, 4, 5, 8],
        "itemsize": CANFD_MTU,
    }
)


@dataclass(frozen=True, slots=True)
class RawChunk:
    """Frames received in one bulk call, in arrival order.

    ``ts`` (n,) s (kernel receive time); ``ids`` (n,) int64 arbitration IDs (flags removed);
    ``lengths`` (n,) payload bytes; ``data`` (n, 8|64) uint8, zero beyond each length; ``err``,
    ``extended``, ``fd`` (n,) bool.
    """

    ts: np.ndarray
    ids: np.ndarray
    lengths: np.ndarray
    data: np.ndarray
    err: np.ndarray
    extended: np.ndarray
    fd: np.ndarray

    def __len__(self) -> int:
        return int(self.ts.shape[0])

    def columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(ts, ids, data, lengths, err)`` as :meth:`FrameProcessor.process_columns` takes them."""
        return self.ts, self.ids, self.data, self.lengths, self.err

    def messages(self) -> list:
        """The frames as python-can Messages (for python-can's log writers)."""
        import can

        cols = (self.ts.tolist(), self.ids.tolist(), self.lengths.tolist(), self.data)
        flags = (self.err.tolist(), self.extended.tolist(), self.fd.tolist())
        return [
            can.Message(timestamp=t, arbitration_id=i, is_extended_id=x, is_error_frame=e, is_fd=f, dlc=n,
                        data=bytes(d[:n]))
            for t, i, n, d, e, x, f in zip(*cols, *flags, strict=True)
        ]  # fmt: skip


def _libc_recvmmsg():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        f = libc.recvmmsg
    except (OSError, AttributeError):
        return None
    f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
    f.restype = ctypes.c_int
    return f


_RECVMMSG = _libc_recvmmsg()


class BulkReceiver:
    """``recv(timeout)`` -> a :class:`RawChunk` of up to ``max_frames`` frames, or None.

    Parameters
    ----------
    sock : a bound raw CAN socket (python-can's ``bus.socket``; any datagram socket carrying
        ``struct can_frame``/``canfd_frame`` datagrams works, which the tests use).
    max_frames : frames per call (buffers are preallocated for this many).
    bus : the python-can bus the socket belongs to (the reader notices a reconnect by it).

    Raises ``OSError`` from ``select``/``recvmmsg`` (interface down, ...) and ``ValueError`` on
    a closed socket, as python-can's ``recv`` would (the reader reconnects on both).
    """

    def __init__(self, sock: socket.socket, max_frames: int = 512, bus=None) -> None:
        if _RECVMMSG is None:
            raise OSError(errno.ENOSYS, "recvmmsg is not available")
        self.sock = sock
        self.bus = bus
        self.max_frames = n = int(max_frames)
        try:  # kernel timestamps (python-can sets this already; idempotent)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            pass
        self._frames = (ctypes.c_ubyte * (n * CANFD_MTU))()
        self._ctrl = (ctypes.c_ubyte * (n * CONTROL_BYTES))()
        self._iov = (_IoVec * n)()
        self._msgs = (_MMsgHdr * n)()
        base_f, base_c = ctypes.addressof(self._frames), ctypes.addressof(self._ctrl)
        for i in range(n):  # once, at start-up
            self._iov[i].iov_base = base_f + i * CANFD_MTU
            self._iov[i].iov_len = CANFD_MTU
            h = self._msgs[i].msg_hdr
            h.msg_iov = ctypes.addressof(self._iov[i])
            h.msg_iovlen = 1
            h.msg_control = base_c + i * CONTROL_BYTES
            h.msg_controllen = CONTROL_BYTES
        self._ptr = ctypes.addressof(self._msgs)
        self._hdr = np.frombuffer(self._msgs, dtype=_HDR_DTYPE)
        self._rec = np.frombuffer(self._frames, dtype=_FRAME_DTYPE)
        self._cm = np.frombuffer(self._ctrl, dtype=_CTRL_DTYPE)
        self._cols = np.arange(64)
        self.calls = 0  # recvmmsg calls (frames/call = the gain over python-can's recv)

    def recv(self, timeout: float | None) -> RawChunk | None:
        fd = self.sock.fileno()
        if fd < 0:
            raise ValueError("the CAN socket is closed")
        ready, _, _ = select.select([fd], [], [], timeout)
        if not ready:
            return None
        self._hdr["controllen"] = CONTROL_BYTES  # the kernel wrote back the lengths it used
        k = _RECVMMSG(fd, self._ptr, self.max_frames, socket.MSG_DONTWAIT, None)
        self.calls += 1
        if k < 0:
            e = ctypes.get_errno()
            if e in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return None
            raise OSError(e, f"recvmmsg: {os.strerror(e)}")
        if k == 0:
            return None
        return self._parse(k)

    def _parse(self, k: int) -> RawChunk:
        rec, hdr, cm = self._rec[:k], self._hdr[:k], self._cm[:k]
        raw = rec["can_id"].astype(np.int64)
        ext = (raw & CAN_EFF_FLAG) != 0
        ids = np.where(ext, raw & CAN_EFF_MASK, raw & CAN_SFF_MASK)
        fd = hdr["msg_len"] == CANFD_MTU
        lengths = rec["len"].astype(np.int64)
        width = 64 if fd.any() else 8
        lengths = np.minimum(lengths, np.where(fd, 64, 8))
        data = np.where(self._cols[:width] < lengths[:, None], rec["data"][:, :width], 0).astype(np.uint8)
        ok = hdr["controllen"] >= _CTRL_NEED
        ok &= (cm["level"] == socket.SOL_SOCKET) & (cm["type"] == SO_TIMESTAMPNS)
        ts = cm["sec"] + 1e-9 * cm["nsec"]
        if not ok.all():  # no kernel timestamp (not asked for, or truncated): the host's time now
            ts = np.where(ok, ts, time.time())
        return RawChunk(ts, ids, lengths, data, (raw & CAN_ERR_FLAG) != 0, ext, fd)


def bulk_receiver(bus, max_frames: int = 512) -> BulkReceiver | None:
    """A :class:`BulkReceiver` on python-can's SocketCAN bus ``bus``, None for any other bus (or
    where ``recvmmsg`` is not available)."""
    if _RECVMMSG is None or type(bus).__name__ != "SocketcanBus":
        return None
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket) or getattr(socket, "AF_CAN", None) != sock.family:
        return None
    try:
        return BulkReceiver(sock, max_frames, bus=bus)
    except OSError:
        return None
