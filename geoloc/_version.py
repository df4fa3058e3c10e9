"""The package version. The layers read it here, not from the root package, which sits above
them all (its public names come from ``geometry`` and ``models``)."""

__version__ = "0.1.0.dev0"
