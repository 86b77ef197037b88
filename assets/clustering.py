"""Assets of the clustering stage (see docs/architecture.md)."""
