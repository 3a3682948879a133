"""DPI-Mapping: match, fuse and associate dual identities (paper §III).

Depends on numpy, scipy and filterpy only.
"""
