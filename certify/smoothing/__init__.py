"""Policy-smoothing certificates: the bounds for any attacker within a budget (`bounds`) and their
estimation from clean smoothed episodes (`certificate`)."""
