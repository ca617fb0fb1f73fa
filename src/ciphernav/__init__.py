"""ciphernav: secure drone navigation with a policy evaluated on CKKS-encrypted frames."""

__version__ = "0.1.0"
