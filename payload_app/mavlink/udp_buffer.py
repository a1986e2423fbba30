"""UDP receive buffers: ask the kernel for a bigger one, and read how many datagrams it dropped.

A datagram that arrives while its socket's receive buffer is full is dropped by the kernel
before any program sees it. Linux counts those drops per socket in the ``drops`` column of
``/proc/net/udp`` (and ``udp6``); the socket is found by its inode. Elsewhere (or when ``/proc``
is not mounted) the count is unknown and these helpers say so with None.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket

_log = logging.getLogger(__name__)

_PROC_TABLES = ("/proc/net/udp", "/proc/net/udp6")
_INODE_COL, _DROPS_COL = 9, 12


def grow_receive_buffer(sock: socket.socket, asked_bytes: int, name: str) -> int | None:
    """Ask for an ``asked_bytes`` receive buffer on ``sock``; return what the kernel granted
    (Linux reports twice the bytes asked, capped by ``net.core.rmem_max``), None when it refused.
    ``name`` labels the log line that says when the grant is smaller than asked."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, asked_bytes)
        granted = int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError as exc:
        _log.warning("%s: cannot size the receive buffer: %s", name, exc)
        return None
    if granted < asked_bytes:
        _log.warning("%s: receive buffer %d KiB, asked %d KiB: the kernel caps it at net.core.rmem_max "
                     "(install-units ships /etc/sysctl.d/60-payload.conf to raise it)",
                     name, granted // 1024, asked_bytes // 1024)
    return granted


def socket_inode(sock: socket.socket) -> int | None:
    """The inode that names ``sock`` in ``/proc/net/udp``; None when it cannot be read."""
    with contextlib.suppress(OSError):
        return os.fstat(sock.fileno()).st_ino
    return None


def udp_kernel_drops(inode: int) -> int | None:
    """Datagrams the kernel dropped on the UDP socket with this inode (its receive buffer full),
    since the socket was opened; None when the socket is not in ``/proc/net/udp`` or ``udp6``."""
    for table in _PROC_TABLES:
        try:
            with open(table, encoding="ascii") as f:
                lines = f.read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > _DROPS_COL and cols[_INODE_COL] == str(inode):
                return int(cols[_DROPS_COL])
    return None
