"""The package version (one place; read by the manifest and the chunk caches)."""

__version__ = "0.1.0"
