"""The onboard stack with the bus's mutual TLS on: ``oasis run`` hosts a TLS router with the ACL, its worker joins
as a client with the vehicle certificate, and a topside identity sees the worker's health (real processes, real
Zenoh sessions on 127.0.0.1)."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

from onboard import config as config_mod
from onboard.bus import Bus
from onboard.bus.pki import create_pki
from onboard.bus.session import free_tcp_port
from onboard.monitor.link import topside_zenoh


def test_oasis_run_with_tls_serves_its_workers_and_a_read_only_topside(tmp_path, project_root):
    pki = create_pki(tmp_path / "pki")
    port = free_tcp_port()
    ep = f"tls/127.0.0.1:{port}"
    sets = [
        "run.drivers=[]",
        'run.components=["beacon"]',
        'run.extra_components=["beacon=tests.onboard.supervisor.beacon:Beacon"]',
        f'zenoh.listen=["{ep}"]',
        "zenoh.shared_memory=false",
        "zenoh.tls=true",
        f'zenoh.ca_certificate="{pki.ca_pem}"',
        f'zenoh.certificate="{pki.vehicle_pem}"',
        f'zenoh.private_key="{pki.vehicle_key}"',
    ]
    env = dict(os.environ, OASIS_TEST_CONTROL_DIR=str(tmp_path))
    env.pop("OASIS_CONFIG", None)
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "onboard.cli.main", "run"] + [a for s in sets for a in ("--set", s)],
        cwd=project_root,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    topside = None
    try:
        top_cfg = config_mod.from_dict(
            {
                "zenoh": {
                    "tls": True,
                    "ca_certificate": str(pki.ca_pem),
                    "certificate": str(pki.topside_pem),
                    "private_key": str(pki.topside_key),
                },
                "monitor": {"connect": [ep]},
            }
        )
        zc = topside_zenoh(top_cfg)
        deadline = time.monotonic() + 30
        while topside is None:
            try:
                topside = Bus.open(top_cfg, zenoh_cfg=zc)
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        seen: dict[str, str] = {}
        topside.subscribe(
            "health/{component}", lambda m: seen.__setitem__(str(m.component), str(m.status)), component="*"
        )
        deadline = time.monotonic() + 60
        while not (seen.get("beacon", "").startswith("pid ") and "supervisor" in seen):
            assert time.monotonic() < deadline, f"no health through the TLS router: {seen}"
            assert proc.poll() is None, "oasis run exited"
            time.sleep(0.1)
        # a session without the CA's certificate is refused by the same router
        plain = dataclasses.replace(zc, tls=False, connect=[ep.replace("tls/", "tcp/")])
        try:
            Bus.open(top_cfg, zenoh_cfg=plain).close()
            raise AssertionError("a plain TCP session reached the TLS router")
        except Exception as exc:
            assert "Unable to connect" in str(exc) or "ZError" in type(exc).__name__, exc
    finally:
        if topside is not None:
            topside.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
