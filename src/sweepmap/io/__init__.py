"""Reading, validating, writing and importing sessions (docs/session-format.md)."""
