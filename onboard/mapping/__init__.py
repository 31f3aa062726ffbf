"""Semantic landmark mapping: data association, tentative landmarks, relative motion between keyframes for the
odometry factors (``relative``), the iSAM2 mapper (issue 6)."""
