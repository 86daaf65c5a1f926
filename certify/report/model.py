"""The report as a typed document: what report.json holds (format certify-rl/report, version 1).

Certificates are `certify.bounds.certificate.Certificate` objects until the report is written; every
other section is the plain JSON of the stage that computed it (named below). Readers of a written
report get the dict `Report.to_dict()` made, and find terms by `TermId` (certificate.term_value).
"""

from __future__ import annotations

from certify.bounds.certificate import Certificate

FORMAT, VERSION = "certify-rl/report", 1


class Report:
    """report.json's sections by name (each section's `fields`, certify.report.parts), the
    certificates as Certificate objects until written."""

    def __init__(self, fields: dict) -> None:
        self.fields = fields

    @property
    def certificates(self) -> list[Certificate]:
        return self.fields.get("certificates", [])

    def certificate(self, attack: str) -> Certificate:
        """The certificate of the attack with this threat spec (KeyError if the report has none)."""
        for c in self.certificates:
            if c.attack == attack:
                return c
        raise KeyError(f"no certificate for {attack!r}; the report has {[c.attack for c in self.certificates]}")

    def to_dict(self) -> dict:
        """report.json's content: format and version first, then every section's entries."""
        out: dict = {"format": FORMAT, "version": VERSION}
        for k, v in self.fields.items():
            out[k] = [c.to_dict() for c in v] if k == "certificates" else v
        return out
