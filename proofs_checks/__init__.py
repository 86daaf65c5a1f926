"""Property-based checks of the paper's lemmas and theorems (both sides of every inequality)."""
