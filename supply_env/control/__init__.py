"""Controllers (eq. 10, Lloyd, baselines), collision avoidance, the motion step, delivery, the simulator."""
