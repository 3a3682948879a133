"""Files and records: atomic writes, paths, TOML configs, geodesy, the rerun recorder."""
