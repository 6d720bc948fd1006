"""Shipped inputs of pneumaopt: parameter presets (TOML), example logs (CSV), example jobs (TOML)."""
