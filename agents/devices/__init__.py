"""Device drivers (STYLE.md 4): transport (a pyserial URL) -> framing -> a pure parser -> typed data."""
