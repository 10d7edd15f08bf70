"""tracker-lite: Tracker (DreamerV2 extended to tracking control) for a soft finger exoskeleton."""

__version__ = "0.1.0"
