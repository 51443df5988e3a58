"""PLEM Runtime: bring a robot arm up from a description package, over Zenoh."""

__version__ = "0.1.0"

#: The Description Package Protocol version this runtime implements. A package declares the
#: version it was written for in PLEM_COMPAT_VERSION; see plem_runtime.compat for the rule.
PROTOCOL_VERSION = "1.0.0"
