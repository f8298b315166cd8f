"""Importers: exports of instruments recorded outside touchrig, written into a session file."""
