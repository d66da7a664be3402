"""Poses from any bridge over Zenoh: PoseTelemetry on one plain key, read on the agent's session (source: the source, its recording variant, opener and probe), the key's check (config)."""
