"""rdcdrc ground station: link client, setpoint streamer, scenario player, recording, headless commands."""

__version__ = "0.1.0"
