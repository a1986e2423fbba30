"""Boot the host's own root as a throw-away systemd-nspawn container and drive its systemd.

The container is ``systemd-nspawn -D / --volatile=yes``: an empty tmpfs root with the host's
``/usr`` read-only, so systemd boots with a fresh ``/etc`` (sysusers creates the users) and
nothing it writes reaches the host. ``--register=no --keep-unit`` because the host has no
system bus, ``--private-network`` so nothing leaves the container. Files from the host come in
as :class:`Bind` mounts. The host reaches the container's systemd with ``nsenter`` into the
namespaces of its PID 1 (no machined, so no ``systemctl -M``).

Every container runs under ``timeout`` in its own process group; :meth:`Container.stop` halts it
(SIGTERM to nspawn) and, if that is not enough, kills its PID 1 (which ends the whole PID
namespace) and the process group.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

SHOW_PROPERTIES = ("ActiveState", "SubState", "NRestarts", "StatusText", "Result", "ExecMainStatus")
"""The ``systemctl show`` properties :class:`UnitState` holds."""

BOOTED_STATES = ("running", "degraded")
"""``systemctl is-system-running`` answers once start-up has finished (degraded: some unit failed)."""


def unavailable_reason() -> str | None:
    """Why no container can be started on this machine, or None when the tools are there."""
    for tool, package in (("systemd-nspawn", "systemd-container"), ("nsenter", "util-linux")):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (apt-get install -y {package})"
    if os.geteuid() != 0:
        return f"systemd-nspawn needs root; running as uid {os.geteuid()}"
    return None


@dataclass(frozen=True)
class Bind:
    """A host path mounted into the container (``--bind-ro`` / ``--bind``)."""

    host: Path
    container: Path
    read_only: bool = True

    def argument(self) -> str:
        flag = "--bind-ro" if self.read_only else "--bind"
        return f"{flag}={self.host}:{self.container}"


@dataclass(frozen=True)
class UnitState:
    """A unit's state as ``systemctl show`` reports it."""

    active_state: str
    sub_state: str
    n_restarts: int
    status_text: str
    result: str
    exec_main_status: int

    @classmethod
    def parse(cls, show_output: str) -> UnitState:
        """Parse ``KEY=VALUE`` lines of ``systemctl show -p`` (every :data:`SHOW_PROPERTIES` key)."""
        values = dict(line.split("=", 1) for line in show_output.splitlines() if "=" in line)
        missing = [key for key in SHOW_PROPERTIES if key not in values]
        if missing:
            raise ValueError(f"systemctl show output lacks {missing}: {show_output!r}")
        return cls(
            active_state=values["ActiveState"],
            sub_state=values["SubState"],
            n_restarts=int(values["NRestarts"] or 0),
            status_text=values["StatusText"],
            result=values["Result"],
            exec_main_status=int(values["ExecMainStatus"] or 0),
        )

    @property
    def running(self) -> bool:
        """``active (running)``: for Type=notify, READY=1 has been received."""
        return (self.active_state, self.sub_state) == ("active", "running")


def nspawn_command(machine: str, binds: Sequence[Bind], init_args: Sequence[str], lifetime_s: float) -> list[str]:
    """The ``timeout systemd-nspawn ... -b INIT_ARGS`` command line for a volatile host-root container."""
    return [
        "timeout", "--kill-after=10", f"{lifetime_s:.0f}",
        "systemd-nspawn", "--quiet", "--directory=/", "--volatile=yes",
        "--register=no", "--keep-unit", f"--machine={machine}",
        "--private-network", "--link-journal=no", "--console=pipe",
        *(bind.argument() for bind in binds),
        "--boot", *init_args,
    ]


def tiny_boot_error(machine: str, timeout_s: float = 60.0) -> str | None:
    """Boot a bare container straight into poweroff.target; None when that worked, else why not."""
    cmd = nspawn_command(machine, (), ("systemd.unit=poweroff.target",), timeout_s)
    try:
        result = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                timeout=timeout_s + 15, start_new_session=True)
    except subprocess.TimeoutExpired:
        return f"a bare container did not power off within {timeout_s:.0f} s"
    if result.returncode != 0:
        output = (result.stdout + result.stderr).strip()[-1500:]
        return f"systemd-nspawn exited {result.returncode}: {output}"
    return None


def _proc_status(pid: int) -> dict[str, str]:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return {}
    return dict(line.split(":\t", 1) for line in text.splitlines() if ":\t" in line)


def container_init_pid(ancestor_pid: int) -> int | None:
    """Host PID of the container's PID 1: a descendant of ``ancestor_pid`` that is PID 1 in its namespace."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            ppid = _proc_status(int(entry.name)).get("PPid", "").strip()
            if ppid.isdigit():
                children.setdefault(int(ppid), []).append(int(entry.name))
    todo = list(children.get(ancestor_pid, []))
    while todo:
        pid = todo.pop(0)
        nspid = _proc_status(pid).get("NSpid", "").split()
        if len(nspid) > 1 and nspid[-1] == "1":
            return pid
        todo.extend(children.get(pid, []))
    return None


class Container:
    """One booted container; use as a context manager so it is always terminated.

    ``log_path`` receives nspawn's own output and the container's console.
    """

    def __init__(self, machine: str, binds: Sequence[Bind], log_path: Path, *,
                 init_args: Sequence[str] = (), lifetime_s: float = 300.0) -> None:
        self.machine = machine
        self.log_path = log_path
        self._cmd = nspawn_command(machine, binds, init_args, lifetime_s)
        self._proc: subprocess.Popen[bytes] | None = None
        self.init_pid: int | None = None

    def __enter__(self) -> Container:
        with self.log_path.open("wb") as log:
            self._proc = subprocess.Popen(self._cmd, stdin=subprocess.DEVNULL, stdout=log,
                                          stderr=subprocess.STDOUT, start_new_session=True)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def console(self) -> str:
        """The last few kB of nspawn's output and the container's console."""
        return self.log_path.read_text(errors="replace")[-3000:]

    def wait_booted(self, timeout_s: float) -> None:
        """Wait until the container's systemd finished start-up; RuntimeError with the console if not."""
        deadline = time.monotonic() + timeout_s
        answer = ""
        while time.monotonic() < deadline:
            if self._proc is None or self._proc.poll() is not None:
                raise RuntimeError(f"container {self.machine} exited during boot:\n{self.console()}")
            if self.init_pid is None:
                self.init_pid = container_init_pid(self._proc.pid)
            if self.init_pid is not None:
                result = self.exec(["systemctl", "is-system-running"], timeout_s=10, check=False)
                answer = result.stdout.strip()
                if answer in BOOTED_STATES:
                    return
            time.sleep(0.5)
        raise RuntimeError(f"container {self.machine} not booted after {timeout_s:.0f} s "
                           f"(is-system-running: {answer!r}):\n{self.console()}")

    def exec(self, argv: Sequence[str], *, timeout_s: float = 30.0,
             check: bool = True) -> subprocess.CompletedProcess[str]:
        """Run ``argv`` as root inside every namespace of the container (``nsenter -a``)."""
        if self.init_pid is None:
            raise RuntimeError(f"container {self.machine} has not booted")
        result = subprocess.run(["nsenter", f"--target={self.init_pid}", "--all", *argv], stdin=subprocess.DEVNULL,
                                capture_output=True, text=True, timeout=timeout_s)
        if check and result.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} exited {result.returncode} in {self.machine}: "
                               f"{(result.stdout + result.stderr).strip()}")
        return result

    def unit_state(self, unit: str) -> UnitState:
        props = ",".join(SHOW_PROPERTIES)
        return UnitState.parse(self.exec(["systemctl", "show", unit, f"--property={props}"]).stdout)

    def journal(self, unit: str) -> str:
        """The unit's journal: its own output and systemd's messages about it."""
        return self.exec(["journalctl", "--no-pager", "--quiet", "--output=short-monotonic", f"--unit={unit}"]).stdout

    def stop(self, grace_s: float = 20.0) -> None:
        """Halt the container (SIGTERM to nspawn); kill it outright if it is still there after ``grace_s``."""
        proc = self._proc
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGTERM)  # timeout forwards it; nspawn then halts the container
        try:
            proc.wait(grace_s)
            return
        except subprocess.TimeoutExpired:
            pass
        if self.init_pid is not None and _proc_status(self.init_pid):
            os.kill(self.init_pid, signal.SIGKILL)  # ends every process of the container's PID namespace
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def boot_unavailable(machine: str) -> str | None:
    """Why no container named ``machine`` can boot here (nspawn missing, or a tiny boot fails), else None."""
    reason = unavailable_reason()
    if reason is not None:
        return reason
    error = tiny_boot_error(f"{machine}-tiny")
    return None if error is None else f"a systemd-nspawn container cannot boot here: {error}"
