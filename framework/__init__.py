"""mvmocap framework: data contracts, stage registry, pipeline runner and CLI.

No algorithm lives here; every algorithm is a plugin under ``plugins/``.
"""

__version__ = "0.1.0"
