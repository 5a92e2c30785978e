"""The closed loop: the disturbed truth, re-planning guidance, LQR tracking and the study that flies them."""
