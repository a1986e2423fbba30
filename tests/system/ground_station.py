"""A minimal pymavlink ground station for the nspawn system test, one JSON line per message of interest.

Run it inside the container's network namespace (``nsenter --target=PID --net``): it joins the
hub of ``payload-app sitl up`` on ``udpout:127.0.0.1:PORT`` as system 255 / component 190, sends a
GCS HEARTBEAT at 1 Hz and, like a pilot, MAV_CMD_USER_1 (param1 = 1: detection on) to the payload's
supervisor every ``--command-every`` s (repeating is harmless and switches detection back on after
the service restarts). It prints to stdout, flushed, one JSON object per received HEARTBEAT,
ONBOARD_COMPUTER_STATUS, PAYLOAD_TRACK_REPORT and COMMAND_ACK: ``{"type", "src_sys", "src_comp",
"t_mono_s"}`` plus ``command``/``result`` for acks. It stops on SIGTERM or after ``--duration`` s.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import time

from payload_app.mavlink.dialect import load_dialect

MAV_CMD_USER_1 = 31010
WATCHED = ("HEARTBEAT", "ONBOARD_COMPUTER_STATUS", "PAYLOAD_TRACK_REPORT", "COMMAND_ACK")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--port", type=int, default=14550)
    p.add_argument("--supervisor", type=int, default=191, help="the payload's supervisor component id")
    p.add_argument("--command-every", type=float, default=3.0)
    p.add_argument("--duration", type=float, default=600.0)
    args = p.parse_args(argv)

    stop = False

    def on_term(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    dialect = load_dialect("payload_app")
    mav = dialect.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", args.port))
    sock.settimeout(0.2)
    t_end = time.monotonic() + args.duration
    next_heartbeat = next_command = time.monotonic()
    while not stop and time.monotonic() < t_end:
        now = time.monotonic()
        try:
            if now >= next_heartbeat:
                sock.send(dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))  # GCS, active
                next_heartbeat = now + 1.0
            if now >= next_command:
                sock.send(dialect.MAVLink_command_long_message(
                    1, args.supervisor, MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
                next_command = now + args.command_every
            data = sock.recv(65535)
        except (TimeoutError, ConnectionRefusedError):
            continue  # no hub yet (ICMP port unreachable) or nothing this time
        for msg in mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind not in WATCHED:
                continue
            line = {"type": kind, "src_sys": msg.get_srcSystem(), "src_comp": msg.get_srcComponent(),
                    "t_mono_s": round(time.monotonic(), 3)}
            if kind == "COMMAND_ACK":
                line.update(command=msg.command, result=msg.result)
            print(json.dumps(line), flush=True)
    sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
