"""``payload-app install-units``: put the systemd units, users and directories in place.

The unit files in ``systemd/`` name the venv as ``/opt/payload/venv``; installation replaces
that with the venv this command runs from, so an operator's checkout anywhere works.

The shipped unit allows only loopback IP traffic and the GPU's device nodes. What a profile
needs beyond that is rendered from the profile itself into the drop-in
``payload@PROFILE.service.d/profile.conf`` (:func:`render_profile_dropin`): ``IPAddressAllow=``
for the hosts of ``link.url`` and ``report.adsb_mirror_url`` and ``DeviceAllow=`` for the
configured camera devices and the serial autopilot port. Re-run ``install-units`` after
changing those keys (``systemctl daemon-reload`` is part of it). ``sysctl.d/60-payload.conf``
raises ``net.core.rmem_max`` for the link's UDP receive buffer; systemd applies it at boot (it is
not applied here: a container may not write the host's ``/proc/sys``; ``sysctl --system`` does).
"""

from __future__ import annotations

import argparse
import ipaddress
import shutil
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from payload_app.config import PayloadConfig

UNIT_VENV_PLACEHOLDER = "/opt/payload/venv"
REPO_ROOT = Path(__file__).resolve().parents[2]
SYSTEMD_DIR = REPO_ROOT / "systemd"
UNIT_FILES = ("payload@.service", "payload.target")


@dataclass(frozen=True)
class InstallPlan:
    """Where each file goes below ``root`` (``/`` on a real aircraft)."""

    root: Path
    venv: Path
    profile: str

    @property
    def unit_dir(self) -> Path:
        return self.root / "etc/systemd/system"

    def files(self) -> dict[Path, str]:
        out: dict[Path, str] = {}
        for name in UNIT_FILES:
            text = (SYSTEMD_DIR / name).read_text()
            out[self.unit_dir / name] = text.replace(UNIT_VENV_PLACEHOLDER, str(self.venv))
        out[self.root / "etc/sysusers.d/payload.conf"] = (SYSTEMD_DIR / "payload.sysusers.conf").read_text()
        out[self.root / "etc/tmpfiles.d/payload.conf"] = (SYSTEMD_DIR / "payload.tmpfiles.conf").read_text()
        out[self.root / "etc/sysctl.d/60-payload.conf"] = (SYSTEMD_DIR / "payload.sysctl.conf").read_text()
        return out


def _host_addresses(host: str) -> list[str]:
    """IP addresses for ``IPAddressAllow=``: the literal, or what ``host`` resolves to now."""
    try:
        return [str(ipaddress.ip_address(host))]
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_UDP)
    except OSError as exc:
        raise ValueError(f"cannot resolve {host!r} for IPAddressAllow=: {exc}") from None
    return sorted({str(info[4][0]) for info in infos})


def _device_node(device: str) -> str | None:
    """The ``/dev`` node a camera setting opens (a bare index ``N`` is ``/dev/videoN``), else None."""
    if device.isdigit():
        return f"/dev/video{device}"
    return device if device.startswith("/dev/") else None


def render_profile_dropin(cfg: PayloadConfig) -> str:
    """``profile.conf`` for ``payload@PROFILE``: the IP addresses and device nodes ``cfg`` needs.

    ``udpin`` on a wildcard address accepts a ground station from anywhere, so it allows any
    address (narrow it with ``IPAddressAllow=`` in another drop-in if the peers are known).
    Raises ``ValueError`` when a URL's host does not resolve.
    """
    from payload_app.mavlink.urls import parse_url

    allow: list[str] = []
    devices: list[str] = []
    notes: list[str] = []
    urls = [("link.url", cfg.link.url)]
    if cfg.report.adsb_mirror_url:
        urls.append(("report.adsb_mirror_url", cfg.report.adsb_mirror_url))
    for key, text in urls:
        url = parse_url(text, default_baud=cfg.link.baud)
        if url.kind == "serial":
            devices.append(url.device)
        elif url.kind == "udpin" and ipaddress.ip_address(_host_addresses(url.host)[0]).is_unspecified:
            allow.append("any")
            notes.append(f"# {key} = {text!r} listens on every address: any peer may reach it.")
        else:
            allow += _host_addresses(url.host)
    if cfg.sensors.source == "opencv":
        for camera in (cfg.sensors.rgb, cfg.sensors.thermal):
            node = _device_node(camera.device)
            if node is not None:
                devices.append(node)
    if cfg.sensors.source == "opencv" and cfg.sensors.event.device.startswith("/dev/"):
        devices.append(cfg.sensors.event.device)
    lines = [f"# Rendered by `payload-app install-units` from profile {cfg.service.profile!r}: what its",
             "# MAVLink URLs and devices need beyond the unit's loopback and GPU. Re-run it after editing them.",
             *notes, "[Service]"]
    beyond_loopback = (a for a in allow if a == "any" or not ipaddress.ip_address(a).is_loopback)
    lines += [f"IPAddressAllow={a}" for a in dict.fromkeys(beyond_loopback)]
    lines += [f"DeviceAllow={d} rw" for d in dict.fromkeys(devices)]
    return "\n".join(lines) + "\n"


def render_units(venv: Path, dest: Path) -> list[Path]:
    """Write the unit files with ``venv`` substituted into ``dest``; returns their paths."""
    dest.mkdir(parents=True, exist_ok=True)
    plan = InstallPlan(root=Path("/"), venv=venv, profile="")
    paths = []
    for path, text in plan.files().items():
        if path.parent == plan.unit_dir:
            target = dest / path.name
            target.write_text(text)
            paths.append(target)
    return paths


def install(plan: InstallPlan, *, reload: bool) -> list[str]:
    """Write every file, the profile's config when absent and the drop-in rendered from it.

    Raises :class:`~payload_app.config.ConfigError` (nothing of the drop-in written) when the
    profile is invalid and ``ValueError`` when one of its hosts does not resolve.
    """
    from payload_app.config import load_config

    done = []
    for path, text in plan.files().items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        done.append(f"wrote {path}")
    config = plan.root / "etc/payload" / f"{plan.profile}.toml"
    if not config.exists():
        config.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(REPO_ROOT / "config" / "payload.example.toml", config)
        done.append(f"wrote {config} (from config/payload.example.toml: edit it)")
    dropin = plan.unit_dir / f"payload@{plan.profile}.service.d" / "profile.conf"
    dropin_text = render_profile_dropin(load_config(config, environ={"PAYLOAD_SERVICE__PROFILE": plan.profile}))
    dropin.parent.mkdir(parents=True, exist_ok=True)
    dropin.write_text(dropin_text)
    done.append(f"wrote {dropin} (IP addresses and devices of the profile)")
    if reload:
        for cmd in (["systemd-sysusers"], ["systemd-tmpfiles", "--create"], ["systemctl", "daemon-reload"]):
            subprocess.run(cmd, check=True)
            done.append("ran " + " ".join(cmd))
    return done


def _handle(args: argparse.Namespace) -> int:
    from payload_app.config import ConfigError

    root = args.root
    plan = InstallPlan(root=root, venv=Path(sys.prefix), profile=args.profile)
    try:
        done = install(plan, reload=root == Path("/") and not args.no_reload)
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        print("payload-app: the profile is invalid: no drop-in rendered", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"payload-app: {exc}", file=sys.stderr)
        return 2
    for line in done:
        print(line)
    print(f"next: edit /etc/payload/{args.profile}.toml, then systemctl enable --now payload@{args.profile}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("install-units", help="install systemd units, sysusers, tmpfiles and sysctl snippets")
    p.add_argument("--root", type=Path, default=Path("/"), help="install below this root (default /)")
    p.add_argument("--profile", default="sitl", help="profile whose config to create if missing")
    p.add_argument("--no-reload", action="store_true", help="do not run sysusers/tmpfiles/daemon-reload")
    p.set_defaults(handler=_handle)
