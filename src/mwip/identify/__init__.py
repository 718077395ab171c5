"""Parameter identification from logged experiments (placeholder, filled below)."""
