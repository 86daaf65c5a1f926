"""Running episodes at scale: TD-sample collection under a threat, the sweep runner and its store,
the attack suite, multi-seed runs and the method comparison's suites."""
