"""rov-companion: DOBMPC trajectory tracking for a BlueROV2 running ArduSub."""

__version__ = "0.1.0"
