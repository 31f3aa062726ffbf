"""Zenoh sessions built from the ``[zenoh]`` config section.

Facts this relies on (shared/reference/dependencies.md 2b): ``listen`` must always be set (the
peer default binds every interface); multicast scouting is off unless configured; sessions must
be closed or a callback subscriber hangs interpreter exit.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Sequence

import zenoh

from onboard.bus.streams import KEY_ROOT
from onboard.config import ConfigError, ZenohConfig


def zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """Translate the OASIS ``[zenoh]`` section into a zenoh.Config."""
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    zc.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(bool(cfg.multicast_scouting)))
    zc.insert_json5("scouting/gossip/enabled", json.dumps(bool(cfg.gossip_scouting)))
    zc.insert_json5("transport/shared_memory/enabled", json.dumps(bool(cfg.shared_memory)))
    # Zenoh's default is 2 batches per priority: a burst of small express messages (or one large
    # fragmented frame) then overflows in a millisecond and DROP streams drop (streams.py).
    n = int(cfg.tx_queue_batches)
    zc.insert_json5(
        "transport/link/tx/queue/size",
        json.dumps(
            {
                "control": 2,
                "real_time": n,
                "interactive_high": n,
                "interactive_low": n,
                "data_high": n,
                "data": n,
                "data_low": n,
                "background": 2,
            }
        ),
    )
    if cfg.mode == "client":
        # A client's listen list must be empty; it only dials.
        zc.insert_json5("listen/endpoints", "[]")
    if cfg.tls:
        apply_tls(zc, cfg)
    return zc


# Every message kind the Zenoh ACL knows (security-ecosystem.md 2).
_ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]
# Vehicle certificates may use any key: OASIS streams, the ROS 2 bridge's rmw_zenoh keys
# (``<domain>/...``) and, because ``**`` never matches a verbatim ``@`` chunk, the admin keys
# (streams.ADMIN_KEYS) and rmw_zenoh's liveliness tokens are named too. Topside certificates may
# subscribe to the same keys and publish nothing.
_VEHICLE_KEYS = ["**", f"{KEY_ROOT}/*/@lockstep/**", "@ros2_lv/**"]
_TOPSIDE_KEYS = ["**", "@ros2_lv/**"]


def _check_tls_endpoints(cfg: ZenohConfig) -> None:
    plain = [ep for ep in (*cfg.listen, *cfg.connect) if not ep.strip().startswith("tls/")]
    if cfg.mode == "client":
        plain = [ep for ep in cfg.connect if not ep.strip().startswith("tls/")]
    if plain:
        raise ConfigError(
            f"[zenoh] tls = true but endpoint(s) {plain} are not tls/HOST:PORT; "
            "a plain tcp/ or udp/ endpoint would bypass the certificates"
        )
    for key in ("ca_certificate", "certificate", "private_key"):
        path = getattr(cfg, key)
        if not os.path.isfile(path):
            raise ConfigError(f"[zenoh] {key} = {path!r}: no such file (create them with `oasis security init`)")


def access_control(cfg: ZenohConfig) -> dict:
    """The router's ACL: vehicle certificates do everything, topside certificates only subscribe.

    Flows are seen from the enforcing router: a topside's subscriber declaration comes in
    (ingress) and the samples it receives go out (egress); its own puts would come in and fall to
    ``default_permission: deny`` -- silently dropped at the router.
    """
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "vehicle_all",
                "messages": _ALL_MESSAGES,
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": _VEHICLE_KEYS,
            },
            {
                "id": "topside_subscribe",
                "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": _TOPSIDE_KEYS,
            },
            {
                "id": "topside_receive",
                "messages": ["put", "delete", "liveliness_token", "reply"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": _TOPSIDE_KEYS,
            },
        ],
        "subjects": [
            {"id": "vehicle", "cert_common_names": list(cfg.vehicle_names)},
            {"id": "topside", "cert_common_names": list(cfg.topside_names)},
        ],
        "policies": [
            {"rules": ["vehicle_all"], "subjects": ["vehicle"]},
            {"rules": ["topside_subscribe", "topside_receive"], "subjects": ["topside"]},
        ],
    }


def apply_tls(zc: zenoh.Config, cfg: ZenohConfig) -> None:
    """Mutual TLS with ``cfg``'s certificate on both the listening and the dialling side, and the ACL.

    Both sides need ``enable_mtls`` (on a client it is what presents the certificate); the ACL is
    configured on sessions that accept connections (router, peer), the only place it is enforced.
    """
    _check_tls_endpoints(cfg)
    tls = {
        "root_ca_certificate": cfg.ca_certificate,
        "enable_mtls": True,
        "verify_name_on_connect": bool(cfg.verify_name),
        "connect_certificate": cfg.certificate,
        "connect_private_key": cfg.private_key,
    }
    if cfg.mode != "client":
        tls.update(listen_certificate=cfg.certificate, listen_private_key=cfg.private_key)
    zc.insert_json5("transport/link/tls", json.dumps(tls))
    if cfg.access_control and cfg.mode != "client":
        zc.insert_json5("access_control", json.dumps(access_control(cfg)))


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    return zenoh.open(zenoh_config(cfg))


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """An unused TCP port on ``host`` (for tests and local simulations)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def loopback(listen_port: int | None = None, connect_ports: Sequence[int] = (), mode: str = "peer") -> ZenohConfig:
    """A ``[zenoh]`` section for loopback-only use: 127.0.0.1, no multicast, no gossip."""
    listen = [f"tcp/127.0.0.1:{listen_port if listen_port is not None else free_tcp_port()}"]
    return ZenohConfig(
        mode=mode,
        listen=listen,
        connect=[f"tcp/127.0.0.1:{p}" for p in connect_ports],
        multicast_scouting=False,
        gossip_scouting=False,
        shared_memory=False,
    )
