"""emir-console: a terminal operator console for eMIR educational mobile robots."""

__version__ = "0.1.0"
