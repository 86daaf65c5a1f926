"""Statistics with stated guarantees: bounded-mean confidence bounds, the episode bootstrap of the
W1 gap, exact 1-D Wasserstein-1 (batch and streaming), Rademacher terms, the sound return
support, and the multi-seed aggregates."""
