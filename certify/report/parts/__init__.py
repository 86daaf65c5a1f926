"""The sections of `certify report`, one module each (certify.report.section): each declares its
statements and tasks, computes from what it needs, names its report.json entries and renders
itself. A new section is one new module here plus its test."""
