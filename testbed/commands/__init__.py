"""CLI command modules: one per command or group, registered on :data:`testbed.cli.app`."""
