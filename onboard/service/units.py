"""The systemd unit of the onboard stack and ``oasis service install``.

One unit, ``oasis.service``, runs the supervisor (``oasis run``): ``Type=notify`` (it sends
READY=1 once every unit reported health), ``NotifyAccess=main`` (only the supervisor may notify;
its workers get no ``$NOTIFY_SOCKET``), ``WatchdogSec=`` (the supervisor pings only while its
loop runs and its bus session works), ``Restart=on-failure`` with a start limit, configuration
from ``/etc/oasis/oasis.toml`` (checked by ``ExecStartPre``), logs to the journal. The
supervisor restarts single workers itself; systemd restarts the whole stack when the supervisor
dies or hangs. ``KillMode=mixed``: SIGTERM goes to the supervisor, which stops its workers in
order; whatever is left when ``TimeoutStopSec`` expires is SIGKILLed by systemd.

Least privilege (systemd.exec(5), security-ecosystem.md 8): a dedicated system user ``oasis``
(groups dialout for serial, video for cameras), no capabilities, no new privileges, a read-only
system and no /home, a private /tmp, only IP/Unix/netlink sockets, devices limited to serial
ports and cameras, state in ``StateDirectory=oasis`` (/var/lib/oasis: dive state, checkpoints,
the bus certificates under pki/) and ``LogsDirectory=oasis`` (/var/log/oasis: recordings).
``CPUWeight`` below the default 100 and no negative ``Nice``, so the stack (and its ONNX
perception) cannot starve mavlink-router, which carries the pilot's joystick; ``MemoryMax``
bounds it. ``systemd-analyze security --offline=true`` rates the default unit about 2
("OK"); a test keeps it at or below :data:`MAX_EXPOSURE`.

``systemd/oasis.service`` in the repository is :func:`render_unit` with the defaults (a test
keeps the two identical).
"""

from __future__ import annotations

import grp
import os
import pwd
import shutil
import stat
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from onboard.config import DEFAULT_CONFIG_PATH, OasisConfig, to_toml

UNIT_NAME = "oasis.service"
UNIT_DIR = Path("/etc/systemd/system")
DEFAULT_EXEC = "/opt/oasis/.venv/bin/oasis"
DEFAULT_USER = "oasis"
STATE_DIR = Path("/var/lib/oasis")
MAX_EXPOSURE = 2.5  # systemd-analyze security, of 10

# The sandbox (systemd.exec(5)); see the module docstring for why each is safe for the stack.
HARDENING: tuple[str, ...] = (
    "NoNewPrivileges=yes",
    "CapabilityBoundingSet=",
    "AmbientCapabilities=",
    "ProtectSystem=strict",
    "ProtectHome=yes",
    "PrivateTmp=yes",
    "UMask=0077",
    "StateDirectory=oasis",
    "LogsDirectory=oasis",
    "CacheDirectory=oasis",
    "Environment=HOME=/var/lib/oasis",
    "Environment=XDG_CACHE_HOME=/var/cache/oasis",
    "RestrictAddressFamilies=AF_INET AF_INET6 AF_UNIX AF_NETLINK",
    "DevicePolicy=closed",
    "DeviceAllow=char-ttyUSB rw",
    "DeviceAllow=char-ttyACM rw",
    "DeviceAllow=char-ttyAMA rw",
    "DeviceAllow=char-video4linux rw",
    "ProtectKernelTunables=yes",
    "ProtectKernelModules=yes",
    "ProtectKernelLogs=yes",
    "ProtectControlGroups=yes",
    "ProtectClock=yes",
    "ProtectHostname=yes",
    "ProtectProc=invisible",
    "RestrictNamespaces=yes",
    "RestrictRealtime=yes",
    "RestrictSUIDSGID=yes",
    "LockPersonality=yes",
    "RemoveIPC=yes",
    "SystemCallArchitectures=native",
    "SystemCallFilter=@system-service",
    "SystemCallFilter=~@privileged",
    "SystemCallErrorNumber=EPERM",
)
EXIT_CONFIG_ERRORS = "2 78"  # `oasis run`: bad config / missing unit; a worker: EX_CONFIG


@dataclass(frozen=True)
class UnitOptions:
    """What varies between installations."""

    exec_path: str = DEFAULT_EXEC
    config_path: str = str(DEFAULT_CONFIG_PATH)
    user: str = DEFAULT_USER
    groups: tuple[str, ...] = ("dialout", "video")
    memory_max: str = "1G"
    cpu_weight: int = 50
    watchdog_s: int = 10
    start_timeout_s: int = 120
    stop_timeout_s: int = 20
    restart_s: int = 3
    verbose: bool = True


def render_unit(opts: UnitOptions = UnitOptions()) -> str:
    """The text of ``oasis.service``."""
    run = f"{opts.exec_path} run --config {opts.config_path}" + (" -v" if opts.verbose else "")
    user = [f"User={opts.user}", f"Group={opts.user}", f"SupplementaryGroups={' '.join(opts.groups)}"]
    lines = [
        "# OASIS onboard stack on the BlueROV2 companion computer. Written by `oasis service install`.",
        "# One supervisor (`oasis run`) starts a worker process per driver/component group, watches",
        "# their health on the bus and restarts them; systemd restarts the supervisor.",
        "#   journalctl -u oasis -f        logs",
        "#   oasis service status          health of every component (from the bus)",
        "[Unit]",
        "Description=OASIS opti-acoustic semantic SLAM (onboard stack)",
        "Documentation=https://github.com/oasis-slam/oasis",
        "After=network-online.target",
        "Wants=network-online.target",
        "StartLimitIntervalSec=300",
        "StartLimitBurst=5",
        "",
        "[Service]",
        "Type=notify",
        "NotifyAccess=main",
        f"Environment=OASIS_CONFIG={opts.config_path}",
        "Environment=PYTHONUNBUFFERED=1",
        f"ExecStartPre={opts.exec_path} config check {opts.config_path}",
        f"ExecStart={run}",
        f"WatchdogSec={opts.watchdog_s}s",
        f"TimeoutStartSec={opts.start_timeout_s}s",
        f"TimeoutStopSec={opts.stop_timeout_s}s",
        "KillMode=mixed",
        "Restart=on-failure",
        f"RestartSec={opts.restart_s}s",
        f"RestartPreventExitStatus={EXIT_CONFIG_ERRORS}",
        "StandardOutput=journal",
        "StandardError=journal",
        "SyslogIdentifier=oasis",
        "# Least privilege: a system user, no capabilities, a read-only system (`oasis service install`",
        "# creates the user; `systemd-analyze security oasis.service` rates this unit).",
        *user,
        *HARDENING,
        "# Below the default weight (100) and no negative Nice: perception must not starve mavlink-router.",
        f"CPUWeight={opts.cpu_weight}",
        f"MemoryMax={opts.memory_max}",
        "",
        "[Install]",
        "WantedBy=multi-user.target",
    ]
    return "\n".join(lines) + "\n"


def default_exec_path() -> str:
    """The ``oasis`` program of this installation (the venv's script beside the interpreter)."""
    beside = Path(sys.executable).with_name("oasis")
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which("oasis")
    if found:
        return str(Path(found).resolve())
    return DEFAULT_EXEC


def _modifiable_by_others(path: Path, *, ancestor: bool) -> str | None:
    """Why a non-root user could change ``path`` (or None). A root-owned sticky directory (/tmp)
    is fine as an ancestor: nobody else can rename or replace what root created in it."""
    try:
        st = path.stat()
    except OSError as exc:
        return f"{path}: cannot be checked ({exc.strerror or exc})"
    if st.st_uid != 0:
        return f"{path} is owned by uid {st.st_uid}, not root"
    if st.st_mode & 0o022 and not (ancestor and stat.S_ISDIR(st.st_mode) and st.st_mode & stat.S_ISVTX):
        return f"{path} is writable by its group or by others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _chain(path: Path) -> list[Path]:
    return [path, *path.parents]


def unsafe_exec_paths(exec_path: str, *, limit: int = 20) -> list[str]:
    """What a non-root user could modify of the code the (root-started) service would run.

    Checks the program, every directory above it, and for a virtual environment every directory
    in it plus the source trees its ``.pth`` files add (an editable install runs a checkout).
    """
    exe = Path(exec_path)
    if not exe.exists():
        return [f"{exe} does not exist"]
    problems: list[str] = []
    seen: set[Path] = set()

    def check(path: Path, ancestor: bool) -> None:
        if path in seen or len(problems) >= limit:
            return
        seen.add(path)
        why = _modifiable_by_others(path, ancestor=ancestor)
        if why:
            problems.append(why)

    def check_tree(root: Path) -> None:
        for p in _chain(root)[1:]:
            check(p, True)
        for dirpath, dirnames, _files in os.walk(root):
            dirnames[:] = [d for d in dirnames if d != "__pycache__"]
            check(Path(dirpath), False)
            if len(problems) >= limit:
                return

    resolved = exe.resolve()
    check(resolved, False)
    for p in _chain(resolved)[1:]:
        check(p, True)
    venv = exe.absolute().parent.parent
    if (venv / "pyvenv.cfg").is_file():
        check_tree(venv.resolve())
        for pth in venv.glob("lib/python*/site-packages/*.pth"):
            for line in pth.read_text(errors="replace").splitlines():
                line = line.strip()
                if line and not line.startswith(("#", "import")) and Path(line).is_dir():
                    check_tree(Path(line).resolve())
    return problems


def user_exists(user: str) -> bool:
    try:
        pwd.getpwnam(user)
    except KeyError:
        return False
    return True


def create_user_command(user: str, groups: tuple[str, ...]) -> list[str]:
    """``useradd`` for the service's system user: no login, home = the state directory."""
    present = []
    for g in groups:
        try:
            grp.getgrnam(g)
            present.append(g)
        except KeyError:
            pass
    cmd = [
        "useradd",
        "--system",
        "--user-group",
        "--home-dir",
        str(STATE_DIR),
        "--no-create-home",
        "--shell",
        "/usr/sbin/nologin",
    ]
    if present:
        cmd += ["--groups", ",".join(present)]
    return [*cmd, user]


def config_text(cfg: OasisConfig) -> str:
    header = (
        "# OASIS configuration (written by `oasis service install`). Every key is documented below;\n"
        "# `oasis config check /etc/oasis/oasis.toml` validates it, `oasis config show` prints the effective one.\n"
        '# For topside access set [zenoh] listen to the tether address, e.g. ["tcp/192.168.2.2:7448"].\n\n'
    )
    return header + to_toml(cfg)


@dataclass
class PlannedFile:
    path: Path
    content: str
    action: str  # "write", "overwrite", "keep"


def plan_install(prefix: Path, cfg: OasisConfig, opts: UnitOptions, *, force: bool = False) -> list[PlannedFile]:
    """The files ``oasis service install`` writes under ``prefix`` (``/`` for a real install)."""
    unit_path = prefix / UNIT_DIR.relative_to("/") / UNIT_NAME
    conf_path = prefix / Path(opts.config_path).relative_to("/")
    files = [PlannedFile(unit_path, render_unit(opts), "overwrite" if unit_path.exists() else "write")]
    conf_action = "write" if not conf_path.exists() else "overwrite" if force else "keep"
    files.append(PlannedFile(conf_path, config_text(cfg), conf_action))
    return files


def apply_install(files: list[PlannedFile]) -> list[str]:
    """Write the planned files; returns one line per file saying what happened."""
    done = []
    for f in files:
        if f.action == "keep":
            done.append(f"kept     {f.path} (exists; --force overwrites it)")
            continue
        f.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.path.with_name(f.path.name + ".tmp")
        tmp.write_text(f.content, encoding="utf-8")
        os.replace(tmp, f.path)
        done.append(f"{'wrote' if f.action == 'write' else 'replaced':8} {f.path}")
    return done


def systemctl(*args: str) -> tuple[int, str]:
    """Run systemctl if there is one; (returncode, output). (127, reason) without systemctl."""
    exe = shutil.which("systemctl")
    if exe is None:
        return 127, "systemctl not found"
    try:
        r = subprocess.run([exe, *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return 1, str(exc)
    return r.returncode, (r.stdout + r.stderr).strip()
