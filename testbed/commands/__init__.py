"""CLI command modules. Each module adds its commands to :data:`testbed.cli.app` on import."""
