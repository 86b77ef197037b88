"""Assets of the ingest stage (see docs/architecture.md)."""
