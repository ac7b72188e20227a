"""Benchmarks: ``safelearn bench NAME --out reports/`` (JSON + Markdown + figures)."""
