"""The threat kinds, one module each (or one per family of near-identical kinds); each registers
itself with certify.attacks.kind.register. A new threat is one new module here plus its test:
every caller finds it through the registry (certify.attacks.kind.kind_named / kinds)."""
