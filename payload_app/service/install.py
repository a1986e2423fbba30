"""``payload-app install-units``: put the systemd units, users and directories in place.

The unit files in ``systemd/`` name the venv as ``/opt/payload/venv``; installation replaces
that with the venv this command runs from, so an operator's checkout anywhere works.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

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
        return out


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
    """Write every file (and the profile's config when absent); return what was done."""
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
    if reload:
        for cmd in (["systemd-sysusers"], ["systemd-tmpfiles", "--create"], ["systemctl", "daemon-reload"]):
            subprocess.run(cmd, check=True)
            done.append("ran " + " ".join(cmd))
    return done


def _handle(args: argparse.Namespace) -> int:
    root = args.root
    plan = InstallPlan(root=root, venv=Path(sys.prefix), profile=args.profile)
    for line in install(plan, reload=root == Path("/") and not args.no_reload):
        print(line)
    print(f"next: edit /etc/payload/{args.profile}.toml, then systemctl enable --now payload@{args.profile}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("install-units", help="install systemd units, sysusers and tmpfiles snippets")
    p.add_argument("--root", type=Path, default=Path("/"), help="install below this root (default /)")
    p.add_argument("--profile", default="sitl", help="profile whose config to create if missing")
    p.add_argument("--no-reload", action="store_true", help="do not run sysusers/tmpfiles/daemon-reload")
    p.set_defaults(handler=_handle)
