"""Maps that outlive a dive: save the landmarks of one dive, start the next dive in the same site from them.

A map file (``oasis map save FILE``) holds the promoted landmarks of a dive in its world frame
(NED, metres): position, 3x3 covariance, the running embedding (rows x dim, unit rows), the
observation count and the class votes; written atomically as npz with a JSON header
(:func:`onboard.state.encode_tree`, no pickle).

A dive started with a prior map (``mapper.prior_map = FILE``, ``oasis run --set mapper.prior_map=FILE``,
or ``oasis map load FILE``, which installs it as the state directory's ``prior_map.npz`` for the next
dive that does not resume) seeds the mapper with those landmarks as promoted landmarks held by a
``PriorFactorPoint3`` each (their saved covariance), and gives the first keyframe a wide prior
(``mapper.prior_map_start_sigma_m`` on north/east, ``mapper.prior_map_start_yaw_sigma_deg`` on the
heading) instead of pinning it at the EKF's start: the new dive's world frame is where its EKF
started, the old map's is where the old one did, and the first re-observed landmark pulls the pose
into the old map's frame (the correction the autopilot gets is then that offset, through the
correction's declared-reset logic).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from onboard.state import atomic_write_bytes, decode_tree, encode_tree, state_dir

log = logging.getLogger("oasis.mapping.prior_map")
FORMAT = "oasis-map-1"
INSTALLED_NAME = "prior_map.npz"


def landmarks_of_table(table: Any) -> list[dict]:
    """The promoted landmarks of a :class:`onboard.mapping.landmarks.LandmarkTable` as map records."""
    out = []
    for lm in sorted(table.promoted(), key=lambda x: x.id):
        emb = lm.embedding
        out.append(
            {
                "id": int(lm.id),
                "position": np.asarray(lm.position, dtype=float),
                "cov": np.asarray(lm.cov, dtype=float),
                "embedding": None if emb is None else np.asarray(emb, dtype=float),
                "embedding_kind": lm.embedding_kind,
                "count": int(lm.count),
                "class_counts": [[int(k), int(v)] for k, v in lm.class_counts.items()],
            }
        )
    return out


def landmarks_of_checkpoint(tree: dict) -> list[dict]:
    """The promoted landmarks of a saved mapper checkpoint tree (onboard/mapping/checkpoint.py)."""
    table = tree.get("state", tree).get("table", {})
    out = []
    for d in table.get("landmarks", []):
        if d.get("tentative"):
            continue
        emb = d.get("emb_sum")
        if emb is not None:
            emb = np.asarray(emb, dtype=float)
            emb = emb / np.maximum(np.linalg.norm(emb, axis=1, keepdims=True), 1e-12)
        out.append(
            {
                "id": int(d["id"]),
                "position": np.asarray(d["position"], dtype=float),
                "cov": np.asarray(d["cov"], dtype=float),
                "embedding": emb,
                "embedding_kind": str(d.get("embedding_kind", "")),
                "count": int(d.get("count", 1)),
                "class_counts": [list(map(int, kv)) for kv in d.get("class_counts", [])],
            }
        )
    return out


def save_map(path: Path, landmarks: list[dict], *, source: str = "") -> None:
    """Write a map file (atomic)."""
    atomic_write_bytes(Path(path), encode_tree({"format": FORMAT, "source": source, "landmarks": landmarks}))


def load_map(path: Path) -> list[dict]:
    """The landmark records of a map file; ValueError when it is not one."""
    try:
        tree = decode_tree(Path(path).read_bytes())
    except (OSError, KeyError) as exc:
        raise ValueError(f"{path}: cannot read the map: {exc}") from exc
    except Exception as exc:  # a zip/npz that is not ours
        raise ValueError(f"{path}: not an OASIS map ({exc.__class__.__name__})") from exc
    if not isinstance(tree, dict) or tree.get("format") != FORMAT:
        raise ValueError(
            f"{path}: not an OASIS map file (format {tree.get('format') if isinstance(tree, dict) else '?'})"
        )
    out = []
    for d in tree.get("landmarks", []):
        p, c = np.asarray(d["position"], dtype=float), np.asarray(d["cov"], dtype=float)
        if p.shape != (3,) or c.shape != (3, 3) or not (np.isfinite(p).all() and np.isfinite(c).all()):
            raise ValueError(f"{path}: landmark {d.get('id')} is malformed")
        if np.linalg.eigvalsh(0.5 * (c + c.T))[0] <= 0:
            raise ValueError(f"{path}: landmark {d.get('id')} has a covariance that is not positive definite")
        out.append(d)
    return out


def prior_map_path(config: Any) -> Path | None:
    """The prior map of a new dive: ``mapper.prior_map``, else one installed by ``oasis map load``, else None."""
    configured = str(getattr(config.mapper, "prior_map", "") or "").strip()
    if configured:
        return Path(configured).expanduser()
    installed = state_dir(config) / INSTALLED_NAME
    return installed if installed.exists() else None


def install_map(config: Any, source: Path) -> Path:
    """``oasis map load``: validate ``source`` and install it as the next fresh dive's prior map."""
    landmarks = load_map(source)
    target = state_dir(config) / INSTALLED_NAME
    save_map(target, landmarks, source=str(source))
    return target
