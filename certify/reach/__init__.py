"""Closed-loop reachability under GNSS spoofing (`certify verify`): the closed-loop step ported to
torch (the counterexample search) and to interval arithmetic (the sound over-approximation),
the reachable-set loop with start-set splitting, and the verdicts."""
