"""Harness: everything that exercises the vehicle code without the vehicle.

- :mod:`onboard.harness.sim`: the simulator (world, trajectories, sensor models) and the device emulators.
- :mod:`onboard.harness.eval`: the evaluation (metrics, ``oasis eval``, ``oasis demo``, the navigation-drift
  measurement, the generated sections of docs/RESULTS.md).
- :mod:`onboard.harness.bench`: the ``oasis bench`` benchmarks, one module per benchmark.
- :mod:`onboard.harness.synthetic`: small synthetic inputs for tests and benchmarks (dives, pings, images).

The harness may import every other layer; nothing outside the harness (and the CLI) imports it.
"""
