"""The verifier's set domains, one module each (certify.reach.domain): found by package discovery,
so a new representation is one new module here."""
