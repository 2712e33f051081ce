"""The ``vlmsafe`` command line."""
