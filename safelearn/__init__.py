"""safelearn."""
