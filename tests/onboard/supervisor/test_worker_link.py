"""The worker hands its process's one MAVLink link to the components that talk to ArduSub, and releases it."""

from __future__ import annotations

from drivers.ardusub import link as link_mod
from drivers.ardusub.driver import ArduSubDriver
from onboard.clock import WallClock
from onboard.config import OasisConfig
from onboard.service import registry
from onboard.service.worker import Worker
from tests.drivers.ardusub.test_link import free_udp_port


def test_link_components_share_the_workers_link_with_the_ardusub_driver(zenoh_pair) -> None:
    a, _b = zenoh_pair
    cfg = OasisConfig()
    cfg.autopilot.endpoint = f"udpin:127.0.0.1:{free_udp_port()}"  # nobody sends: the link just listens
    units = [registry.unit(n, cfg) for n in ("autopilot_output", "health_alerts")]
    assert [u.needs_link for u in units] == [True, True] and not registry.unit("mapper", cfg).needs_link
    worker = Worker(cfg, units)
    worker.bus = a
    try:
        worker._start_components(worker.load())
        output, alerts = worker.components
        assert worker.link is not None and output.link is worker.link and alerts._link is worker.link
        driver = ArduSubDriver(cfg, lambda s, m: None, WallClock())  # the ardusub driver of the same process
        assert driver.link is worker.link
        link_mod.release(driver.link)
    finally:
        worker.bus = None  # the fixture closes its sessions
        worker._shutdown()
    assert worker.link is None and cfg.autopilot.endpoint not in link_mod._SHARED  # the last user stopped it
