"""Observers and control laws: pure numpy on the model's TaskTerms; no simulator here."""
