"""Load a pymavlink dialect module: a bundled one, or our private XML generated on demand.

The private dialect (``dialects/<name>.xml`` in this package) is turned into Python by
pymavlink's mavgen the first time it is needed, into a cache keyed by the SHA-256 of the XML
and the pymavlink version. Generation writes to a unique temporary file and renames it into
place, so two processes generating at once both end up importing a complete file.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.util
import io
import os
import re
import shutil
import sys
import tempfile
import threading
import xml.etree.ElementTree as ET
from pathlib import Path
from types import ModuleType

import payload_app.mavlink  # noqa: F401  (sets MAVLINK20 before pymavlink is imported)

PRIVATE_DIALECT_DIR = Path(__file__).with_name("dialects")
"""Folder of this package's dialect XML files."""

CACHE_ENV = "PAYLOAD_APP_DIALECT_CACHE"
"""Environment variable that overrides the generated-dialect cache folder."""

_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_lock = threading.Lock()
_loaded: dict[str, ModuleType] = {}


class DialectError(RuntimeError):
    """The dialect cannot be found or generated."""


def _bundled_xml_dir() -> Path:
    import pymavlink.dialects.v20 as v20

    return Path(v20.__file__).parent


def _pymavlink_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymavlink")
    except PackageNotFoundError:  # pragma: no cover - vendored pymavlink
        return "unknown"


def cache_dir() -> Path:
    """Where generated dialects live: ``$PAYLOAD_APP_DIALECT_CACHE``, ``$XDG_CACHE_HOME/payload_app``
    or ``~/.cache/payload_app`` (falling back to the temp dir if that is not writable)."""
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    path = Path(base) / "payload_app" / "mavlink_dialects"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = Path(tempfile.gettempdir()) / f"payload_app-{os.getuid()}" / "mavlink_dialects"
    return path


def _includes(xml_path: Path) -> list[str]:
    root = ET.parse(xml_path).getroot()
    return [el.text.strip() for el in root.findall("include") if el.text]


def _stage_sources(xml_path: Path, work: Path) -> Path:
    """Copy the private XML and, transitively, the bundled XMLs it includes into ``work``."""
    bundled = _bundled_xml_dir()
    pending = [xml_path]
    seen: set[str] = set()
    while pending:
        src = pending.pop()
        if src.name in seen:
            continue
        seen.add(src.name)
        shutil.copyfile(src, work / src.name)
        for inc in _includes(src):
            local = xml_path.parent / inc
            candidate = local if local.exists() else bundled / inc
            if not candidate.exists():
                raise DialectError(f"{src.name} includes {inc!r}, found neither in {xml_path.parent} nor in {bundled}")
            pending.append(candidate)
    return work / xml_path.name


def _generate(xml_path: Path, target: Path) -> None:
    from pymavlink.generator import mavgen, mavparse

    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="payload_app_dialect_") as tmp:
        staged = _stage_sources(xml_path, Path(tmp))
        out_base = Path(tmp) / target.stem
        opts = mavgen.Opts(str(out_base), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        log = io.StringIO()
        with contextlib.redirect_stdout(log):
            ok = mavgen.mavgen(opts, [str(staged)])
        generated = out_base.with_suffix(".py")
        if not ok or not generated.exists():
            raise DialectError(f"mavgen failed on {xml_path}:\n{log.getvalue()[-2000:]}")
        fd, partial = tempfile.mkstemp(dir=target.parent, prefix=target.stem, suffix=".partial")
        os.close(fd)
        shutil.copyfile(generated, partial)
        os.replace(partial, target)  # atomic: a concurrent reader sees the old or the new file


def _import_file(module_name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise DialectError(f"cannot import generated dialect {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def _load_private(name: str, xml_path: Path) -> ModuleType:
    digest = hashlib.sha256(xml_path.read_bytes() + _pymavlink_version().encode()).hexdigest()[:16]
    target = cache_dir() / f"{name}_{digest}.py"
    if not target.exists():
        _generate(xml_path, target)
    return _import_file(f"payload_app_mavlink_dialect_{name}_{digest}", target)


def available_dialects() -> list[str]:
    """Names accepted by :func:`load_dialect`: private ones first, then pymavlink's bundled ones."""
    private = sorted(p.stem for p in PRIVATE_DIALECT_DIR.glob("*.xml"))
    bundled = sorted(p.stem for p in _bundled_xml_dir().glob("*.xml"))
    return private + [b for b in bundled if b not in private]


def load_dialect(name: str = "payload_app") -> ModuleType:
    """Return the pymavlink dialect module ``name`` (MAVLink 2).

    ``name`` is a private dialect of this package (``payload_app``: common.xml plus
    ``PAYLOAD_TRACK_REPORT`` and ``PAYLOAD_HEALTH``) or one bundled with pymavlink (``common``,
    ``ardupilotmega``, ...). Modules are cached per process. Raises :class:`ValueError` for an
    unknown name and :class:`DialectError` when generation fails.
    """
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(f"invalid dialect name {name!r}: use letters, digits and '_'")
    with _lock:
        if name in _loaded:
            return _loaded[name]
        xml_path = PRIVATE_DIALECT_DIR / f"{name}.xml"
        if xml_path.exists():
            module = _load_private(name, xml_path)
        elif (_bundled_xml_dir() / f"{name}.py").exists():
            module = importlib.import_module(f"pymavlink.dialects.v20.{name}")
        else:
            raise ValueError(f"unknown MAVLink dialect {name!r}; available: {', '.join(available_dialects())}")
        _loaded[name] = module
        return module
