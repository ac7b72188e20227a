"""Scenario reports: a self-contained HTML page (figures embedded as PNG) and Markdown."""
