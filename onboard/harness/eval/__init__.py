"""Evaluation: trajectory APE/RPE and map precision/recall against simulator ground truth.

- :mod:`onboard.harness.eval.metrics`: the metrics (pure numpy/scipy, no plotting, no bus).
- :mod:`onboard.harness.eval.collect`: turns bus messages (Odometry, LandmarkMap, TruthObjects) into arrays.
- :mod:`onboard.harness.eval.plots`: the figures (matplotlib, Agg backend).
- :mod:`onboard.harness.eval.runner`: ``oasis eval``, the paper's two tables on the built-in scenarios.
"""
