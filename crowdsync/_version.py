"""crowdsync's version, in a module of its own so that the command line reads it without JAX."""

__version__ = "0.3.0"
