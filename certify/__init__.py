"""TD errors, W1 gaps, Lipschitz constants, certificates, the runtime monitor, reports and the CLI."""
