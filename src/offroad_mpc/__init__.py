"""offroad-mpc: terrain-aware predictive drive control of small electric ground robots."""

__version__ = "0.1.0"
