"""Importers: files from other tools into session files."""
