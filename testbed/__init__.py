"""dpi-testbed: the simulated world (PyBullet), its sensors and radios, experiments and the CLI.

Layering: ``pipeline`` (DPI-Mapping maths) and ``detectors`` (raw sensor data to VD features) know
nothing of the experiments; ``testbed`` wires them together. Keep this ``__init__`` free of heavy
imports so that ``import testbed.<module>`` stays cheap.
"""

__version__ = "0.1.0"
