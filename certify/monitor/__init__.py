"""The runtime TD-gap monitor (`runtime`: the API a deployment imports) and its measured
evaluation against baselines (`evaluation`: `certify monitor`)."""

from .runtime import TDGapFallback, TDGapMonitor, calibrate_threshold  # noqa: F401  (the public API)
