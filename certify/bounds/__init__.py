"""The certificate's bounds: Lipschitz brackets of the networks, the TD-telescoping identity and
bound, and Theorem 2's certificate per attack with the population bounds beside it."""
