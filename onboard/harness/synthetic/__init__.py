"""Synthetic inputs for tests and benchmarks: dives with ground truth (``mapping``), navigation sensor streams and
sonar pings (``nav``), underwater-looking images (``perception``)."""
