"""Small helpers both processes use (scheduling, shipped TOML files by name)."""
