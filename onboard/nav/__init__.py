"""Navigation: the odometry EKF (``ekf``, filter math in ``ins``), opti-acoustic fusion (``fusion``, geometry in
``optiacoustic``, ping access in ``sonar_image``). The relative motion for odometry factors is the mapper's
(:mod:`onboard.mapping.relative`)."""
