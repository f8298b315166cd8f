"""touchrig processing: reads session files only (never a driver or the session runner)."""
