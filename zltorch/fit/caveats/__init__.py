"""Checks that keep a fit's summary from misleading (held-out scores decided by one trial)."""
