"""The package's version, its one source: the facade, the ``vlmsafe --version`` line and the wheel read it here."""

__version__ = "0.2.0"
