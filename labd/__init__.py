"""labd: the lab automation daemon for robotic liquid-sloshing experiments."""

__version__ = "0.1.0"
