"""State that survives a restart: the dive identity and atomic component checkpoints.

Where: ``run.state_dir`` (:func:`state_dir`); empty = ``$STATE_DIRECTORY`` when systemd set one
(``StateDirectory=oasis`` -> /var/lib/oasis on the vehicle), else the per-user
``$XDG_STATE_HOME/oasis`` (``~/.local/state/oasis``) for development.

**Dive identity** (:class:`Dive`). ``oasis run`` (the supervisor, or a process run without one)
resolves the dive once at start (:func:`resolve_dive`) and hands it to its workers in the
environment (:data:`DIVE_ENV`), together with the run epoch (``onboard.clock.EPOCH_ENV``). A dive
continues when ``state_dir/dive.json`` was touched less than ``run.resume_max_age_s`` ago (a whole
stack restarted mid-dive by systemd, or after a kill -9); on the same boot (same
``/proc/sys/kernel/random/boot_id``) the dive's epoch is reused too, so stamps before and after the
restart are on one clock. Otherwise a new dive starts with a new id. ``OASIS_NEW_DIVE=1`` (or
``oasis run --new-dive``) forces a new one.

**Checkpoints** (:class:`CheckpointStore`). A component saves a tree of dicts, lists, numbers,
strings and numpy arrays; it is written as one ``.npz`` (arrays) with a JSON header (the tree, with
arrays by reference), to a temporary file that is fsync'ed and renamed over the old one (and the
directory fsync'ed), so a kill -9 at any instant leaves either the previous or the new checkpoint,
never a torn one. No pickle: loading a checkpoint runs no code. A checkpoint is resumed only when
it belongs to the same dive and is younger than ``run.resume_max_age_s``
(:meth:`CheckpointStore.load_for_resume` returns the reason otherwise, for the log and health).
"""

from __future__ import annotations

import io
import json
import logging
import os
import secrets
import tempfile
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.clock import run_epoch_offset_ns, set_run_epoch_offset_ns

log = logging.getLogger("oasis.state")

DIVE_ENV = "OASIS_DIVE_ID"
NEW_DIVE_ENV = "OASIS_NEW_DIVE"
FORMAT = "oasis-checkpoint-1"
_BOOT_ID = Path("/proc/sys/kernel/random/boot_id")


def state_dir(config: Any) -> Path:
    """The configured state directory (``run.state_dir``; see the module docstring for the default)."""
    configured = str(getattr(config.run, "state_dir", "") or "").strip()
    if configured:
        return Path(configured).expanduser()
    systemd = os.environ.get("STATE_DIRECTORY", "").split(":")[0].strip()
    if systemd:
        return Path(systemd)
    base = os.environ.get("XDG_STATE_HOME", "").strip() or str(Path.home() / ".local" / "state")
    return Path(base) / "oasis"


def boot_id() -> str:
    """This boot's id (Linux), "" where unknown: the monotonic clock is comparable only within one boot."""
    try:
        return _BOOT_ID.read_text().strip()
    except OSError:
        return ""


# --- atomic files ------------------------------------------------------------------------------


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temp file in the same directory, fsync, rename, fsync the directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def encode_tree(tree: Any) -> bytes:
    """A tree of dict/list/str/int/float/bool/None/numpy arrays as npz bytes (JSON header + arrays)."""
    arrays: dict[str, Any] = {}

    def walk(x: Any) -> Any:
        if isinstance(x, np.ndarray):
            key = f"a{len(arrays)}"
            arrays[key] = x
            return {"__array__": key}
        if isinstance(x, dict):
            return {str(k): walk(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [walk(v) for v in x]
        if isinstance(x, (np.integer,)):
            return int(x)
        if isinstance(x, (np.floating,)):
            return float(x)
        if isinstance(x, (np.bool_,)):
            return bool(x)
        if x is None or isinstance(x, (str, int, float, bool)):
            return x
        raise TypeError(f"cannot checkpoint a {type(x).__name__}")

    header = json.dumps(walk(tree), allow_nan=True).encode()
    buf = io.BytesIO()
    np.savez(buf, __header__=np.frombuffer(header, dtype=np.uint8), **arrays)
    return buf.getvalue()


def decode_tree(data: bytes) -> Any:
    """Inverse of :func:`encode_tree` (no pickle)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        header = json.loads(bytes(z["__header__"]).decode())
        arrays = {k: z[k] for k in z.files if k != "__header__"}

    def walk(x: Any) -> Any:
        if isinstance(x, dict):
            if set(x) == {"__array__"}:
                return arrays[x["__array__"]]
            return {k: walk(v) for k, v in x.items()}
        if isinstance(x, list):
            return [walk(v) for v in x]
        return x

    return walk(header)


# --- dive identity -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Dive:
    """The dive a run belongs to: its id and, when continued, why."""

    id: str
    continued: bool = False
    note: str = ""


def new_dive_id(now_unix_s: float | None = None) -> str:
    """``YYYYmmddTHHMMSSZ-xxxx``: start time (UTC) plus 16 random bits."""
    t = time.gmtime(time.time() if now_unix_s is None else now_unix_s)
    return time.strftime("%Y%m%dT%H%M%SZ", t) + "-" + secrets.token_hex(2)


class DiveFile:
    """``state_dir/dive.json``: the current dive, its epoch and when the stack was last alive."""

    def __init__(self, directory: Path) -> None:
        self.path = Path(directory) / "dive.json"

    def read(self) -> dict | None:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) and isinstance(data.get("dive_id"), str) else None

    def write(self, dive_id: str, epoch_offset_ns: int) -> None:
        rec = {
            "dive_id": dive_id,
            "boot_id": boot_id(),
            "epoch_offset_ns": int(epoch_offset_ns),
            "alive_unix_s": time.time(),
            "alive_monotonic_ns": time.monotonic_ns(),
        }
        atomic_write_bytes(self.path, json.dumps(rec).encode())


def resolve_dive(directory: Path, max_age_s: float, *, force_new: bool = False) -> tuple[Dive, int | None]:
    """The dive to run in, and the epoch offset to reuse (None = take a new one).

    Continues the dive of ``dive.json`` when it was alive within ``max_age_s`` (judged on the
    monotonic clock on the same boot, else on the wall clock); see the module docstring.
    """
    rec = None if force_new else DiveFile(directory).read()
    if rec is None:
        why = "forced" if force_new else "no earlier dive"
        return Dive(new_dive_id(), False, f"new dive ({why})"), None
    same_boot = bool(rec.get("boot_id")) and rec.get("boot_id") == boot_id()
    try:
        if same_boot:
            age = (time.monotonic_ns() - int(rec["alive_monotonic_ns"])) * 1e-9
        else:
            age = time.time() - float(rec["alive_unix_s"])
    except (KeyError, TypeError, ValueError):
        return Dive(new_dive_id(), False, "new dive (dive.json unreadable)"), None
    if not 0.0 <= age <= max_age_s:
        return Dive(new_dive_id(), False, f"new dive (the last one, {rec['dive_id']}, ended {age:.0f} s ago)"), None
    epoch = int(rec["epoch_offset_ns"]) if same_boot and isinstance(rec.get("epoch_offset_ns"), int) else None
    return Dive(rec["dive_id"], True, f"continuing dive {rec['dive_id']} (alive {age:.1f} s ago)"), epoch


def establish_run(config: Any, *, force_new: bool = False) -> Dive:
    """Resolve the dive and the run epoch for this process and its children (``oasis run``).

    A process that already has a dive (a worker started by the supervisor: :data:`DIVE_ENV` set)
    keeps it. Otherwise the dive is resolved from ``dive.json`` (:func:`resolve_dive`), the epoch of
    a continued dive on the same boot is reused, both are exported to the environment and
    ``dive.json`` is written. Without ``run.persist`` a new dive id is made and nothing is written.
    """
    existing = current_dive_id()
    if existing is not None:
        run_epoch_offset_ns()
        return Dive(existing, True, f"dive {existing} (from the supervisor)")
    force_new = force_new or os.environ.get(NEW_DIVE_ENV, "").strip() not in ("", "0")
    directory = state_dir(config)
    if not getattr(config.run, "persist", True):
        dive, epoch = Dive(new_dive_id(), False, "new dive (run.persist = false)"), None
    else:
        dive, epoch = resolve_dive(directory, config.run.resume_max_age_s, force_new=force_new)
    if epoch is not None:
        set_run_epoch_offset_ns(epoch)
    offset = run_epoch_offset_ns()
    os.environ[DIVE_ENV] = dive.id
    if getattr(config.run, "persist", True):
        try:
            DiveFile(directory).write(dive.id, offset)
        except OSError as exc:
            log.warning("cannot write %s: %s (state will not survive a restart)", directory / "dive.json", exc)
    log.info("%s; state in %s", dive.note, directory)
    return dive


def current_dive_id() -> str | None:
    """The dive id handed down by ``oasis run`` (:data:`DIVE_ENV`), None outside a run (tests, eval)."""
    value = os.environ.get(DIVE_ENV, "").strip()
    return value or None


# --- checkpoints -------------------------------------------------------------------------------


@dataclass
class Resume:
    """What :meth:`CheckpointStore.load_for_resume` found: the state (or None) and why."""

    state: dict | None
    reason: str


class CheckpointStore:
    """Atomic checkpoints of one component under the state directory (see the module docstring).

    ``dive_id`` None disables persistence (no run context): :meth:`save` does nothing and
    :meth:`load_for_resume` returns nothing, saying so.
    """

    def __init__(
        self, directory: Path, name: str, dive_id: str | None, *, interval_s: float = 2.0, max_age_s: float = 30.0
    ) -> None:
        self.directory = Path(directory)
        self.name = name
        self.dive_id = dive_id
        self.interval_s = float(interval_s)
        self.max_age_s = float(max_age_s)
        self.path = self.directory / f"{name}.ckpt.npz"
        self.saved = 0
        self.failures = 0
        self.last_error = ""
        self.last_save_s = 0.0  # time.perf_counter() duration of the last save
        self.skipped = 0  # background saves skipped because the previous one was still writing
        self._last_mono: float | None = None
        self._writer: threading.Thread | None = None
        if self.enabled:  # temp files of writes a kill -9 interrupted
            for stale in self.directory.glob(f".{self.path.name}.*.tmp"):
                try:
                    stale.unlink()
                except OSError:
                    pass

    @classmethod
    def for_component(cls, config: Any, name: str) -> CheckpointStore:
        """The store of component ``name`` for this run (disabled without ``run.persist`` or a dive id)."""
        run = config.run
        dive = current_dive_id() if getattr(run, "persist", True) else None
        return cls(state_dir(config), name, dive, interval_s=run.checkpoint_interval_s, max_age_s=run.resume_max_age_s)

    @property
    def enabled(self) -> bool:
        return self.dive_id is not None

    def due(self) -> bool:
        """Whether ``interval_s`` passed since the last save (monotonic clock)."""
        return self.enabled and (self._last_mono is None or time.monotonic() - self._last_mono >= self.interval_s)

    def save(self, state: dict, stamp_ns: int, *, background: bool = False) -> bool:
        """Write ``state`` (stamped with its run-clock time ``stamp_ns``) atomically. Never raises.

        ``background``: encode and write on a thread (the caller's loop does not wait for the npz encoding
        and the fsync); ``state`` must then hold no array the caller mutates in place afterwards. A save
        while the previous background write is still running is skipped (counted in ``skipped``)."""
        if not self.enabled:
            return False
        self._last_mono = time.monotonic()
        tree = {
            "format": FORMAT,
            "component": self.name,
            "dive_id": self.dive_id,
            "stamp_ns": int(stamp_ns),
            "written_unix_s": time.time(),
            "boot_id": boot_id(),
            "written_monotonic_ns": time.monotonic_ns(),
            "state": state,
        }
        if background:
            if self._writer is not None and self._writer.is_alive():
                self.skipped += 1
                return False
            self._writer = threading.Thread(
                target=self._write, args=(tree,), name=f"oasis-ckpt-{self.name}", daemon=True
            )
            self._writer.start()
            return True
        self.flush()  # a background write still running must not land after (and over) this one
        return self._write(tree)

    def flush(self, timeout_s: float = 10.0) -> None:
        """Wait for a background write to finish."""
        if self._writer is not None:
            self._writer.join(timeout_s)

    def _write(self, tree: dict) -> bool:
        t0 = time.perf_counter()
        try:
            atomic_write_bytes(self.path, encode_tree(tree))
        except (OSError, TypeError, ValueError) as exc:
            self.failures += 1
            self.last_error = f"{exc.__class__.__name__}: {exc}"
            log.warning("%s: checkpoint not written: %s", self.name, self.last_error)
            return False
        self.saved += 1
        self.last_save_s = time.perf_counter() - t0
        return True

    def read(self) -> dict | None:
        """The raw checkpoint tree, or None when absent or unreadable."""
        try:
            tree = decode_tree(self.path.read_bytes())
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            log.warning("%s: checkpoint %s unreadable: %s", self.name, self.path, exc)
            return None
        return tree if isinstance(tree, dict) and tree.get("format") == FORMAT else None

    def load_for_resume(self) -> Resume:
        """The saved state when it is of this dive and young enough; else None and the reason."""
        if not self.enabled:
            return Resume(None, "no persistence (not started by `oasis run`, or run.persist = false)")
        tree = self.read()
        if tree is None:
            return Resume(None, f"fresh start: no checkpoint in {self.directory}")
        if tree.get("dive_id") != self.dive_id:
            return Resume(None, f"fresh start: the checkpoint is of dive {tree.get('dive_id')}, this is {self.dive_id}")
        same_boot = bool(tree.get("boot_id")) and tree.get("boot_id") == boot_id()
        if same_boot:
            age = (time.monotonic_ns() - int(tree.get("written_monotonic_ns", 0))) * 1e-9
        else:
            age = time.time() - float(tree.get("written_unix_s", 0.0))
        if not 0.0 <= age <= self.max_age_s:
            return Resume(
                None, f"fresh start: the checkpoint is {age:.0f} s old (run.resume_max_age_s {self.max_age_s:g} s)"
            )
        state = tree.get("state")
        if not isinstance(state, dict):
            return Resume(None, "fresh start: the checkpoint holds no state")
        state["_stamp_ns"] = int(tree.get("stamp_ns", 0))
        return Resume(state, f"resumed from a checkpoint {age:.1f} s old")


__all__ = [
    "CheckpointStore",
    "Dive",
    "DiveFile",
    "Resume",
    "DIVE_ENV",
    "NEW_DIVE_ENV",
    "atomic_write_bytes",
    "current_dive_id",
    "decode_tree",
    "encode_tree",
    "establish_run",
    "new_dive_id",
    "resolve_dive",
    "state_dir",
]
